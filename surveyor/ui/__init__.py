"""Qt widgets and tabs only; all maths lives in the pure core."""
