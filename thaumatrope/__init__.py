"""The kernel every stage shares, and the ``thaumatrope`` command.

``errors`` (the one error type for bad user input, and its one-line form), ``output`` (checked
output paths and atomic writes), ``gl`` (the headless OpenGL context), ``version`` (the
installed version), ``arguments`` (argument types the commands share) and ``cli`` (the
dispatcher and its table of commands). Every module here but ``cli`` imports no other package
of the project; ``cli`` sits on top of all of them. See ``docs/architecture.md``.
"""
