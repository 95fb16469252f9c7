"""quadrl."""
