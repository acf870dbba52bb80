"""A session: the interface between a trial and whoever answers it (``trial``), and the loop
that runs a participant's trials into the store (``run``)."""
