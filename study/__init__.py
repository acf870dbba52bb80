"""Running studies, in packages by role.

``design`` (the protocol, the assignment of conditions and orders, the stimuli and their probe
truth), ``presentation`` (the window, composition, text screens, the presenter and the display
check), ``session`` (the trial interface and the session loop), ``data`` (the store, export and
merge) and ``observers`` (simulated participants); ``cli`` holds the commands. ``study``
imports ``renderer``, never ``analysis``. See ``docs/study.md`` and ``docs/architecture.md``.
"""
