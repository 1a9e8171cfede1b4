"""Loss terms of the object and scene branches."""
