"""Render benchmarks: our GLSL ray caster beside VTK's volume mappers (``python -m benchmarks.run``)."""
