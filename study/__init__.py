"""Running studies: design, presentation, sessions and their data.

``protocol`` (what a study is, from ``protocols/*.toml``), ``design`` (who sees which scene in
which condition, in which order; station blocks), ``stimuli`` (volumes, stand-ins, stimulus
hashes, probe truth, preparing the cache), ``trial`` (the interface to a responder),
``simulate`` (simulated observers), ``display``, ``compose``, ``text`` and ``presenter`` (the
window and what it shows), ``store`` (the SQLite study database), ``merge`` (station
databases into one study), ``run`` (the session loop), ``export`` (CSV and BIDS) and ``cli``
(the commands). ``study``
imports ``renderer``, never ``analysis``. See ``docs/study.md``.
"""
