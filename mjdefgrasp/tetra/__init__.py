"""tetra stage."""
