# One-message tf2_msgs (TFMessage, the /tf and /tf_static type) built from the PyPI ROS 2 Jazzy
# tooling; scripts/build_tf2_msgs.sh configures it with the venv as prefix.
cmake_minimum_required(VERSION 3.20)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

# The wheels' exported *__rosidl_generator_py targets name the wheel builder's Python and NumPy
# include folders; point them at this machine's (POSEPROBE_PY_INCLUDES, set by the script).
if(POSEPROBE_PY_INCLUDES)
  get_directory_property(_imported IMPORTED_TARGETS)
  foreach(_target IN LISTS _imported)
    if(_target MATCHES "__rosidl_generator_py$")
      set_target_properties(${_target} PROPERTIES
        INTERFACE_INCLUDE_DIRECTORIES "${POSEPROBE_PY_INCLUDES}")
    endif()
  endforeach()
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
