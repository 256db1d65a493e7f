"""Pipeline stage wrappers: each adapts an algorithm package to the Stage protocol."""
