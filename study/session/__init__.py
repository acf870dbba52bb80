"""A session: the interface between a trial and whoever answers it (``trial``), the checks
before a run (``checks``), and the loop that runs a participant's trials into the store (``run``)."""
