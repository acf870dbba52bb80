"""Study runtime: protocol engine, presenter, responses and logging (issues 4 and 5)."""
