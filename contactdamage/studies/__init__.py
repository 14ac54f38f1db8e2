"""The thesis's and the verification studies, one module each (the demos run them)."""
