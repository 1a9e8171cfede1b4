"""Neural fields of the object and scene branches."""
