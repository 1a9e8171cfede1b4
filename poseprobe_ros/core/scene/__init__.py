"""Scene NeRF branch with pose refinement (subsec:stage_1): training, renders and novel-view evaluation."""
