"""From a scene file to the stimuli: volumes and their readers, transfer functions, the stereo
camera, the GPU ray caster and its float64 reference, the thaumatrope stages, stimuli and their
cache. ``renderer`` imports only the kernel (``thaumatrope``) and ``data_schema``; see
``docs/architecture.md``."""
