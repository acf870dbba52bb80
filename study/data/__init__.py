"""The study's data: the SQLite database that owns every table (``store``), its export to CSV
and BIDS (``export``), and station databases merged into one study (``merge``)."""
