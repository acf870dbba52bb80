"""Running studies: everything but the window (issue 4); the window presenter comes next.

By role (as Expyriment's design / io / control): ``protocol`` (what a study is, from
``protocols/*.toml``), ``design`` (who sees which scene in which condition, in which order),
``stimuli`` (volumes, stand-ins, stimulus hashes, probe truth), ``trial`` (the interface to a
responder), ``simulate`` (simulated observers), ``store`` (the SQLite study database),
``run`` (the session loop), ``export`` (CSV and BIDS) and ``cli`` (the commands). ``study``
imports ``renderer``, never ``analysis``. See ``docs/study.md``.
"""
