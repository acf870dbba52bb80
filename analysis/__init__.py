"""Statistics, tables, figures and reports from study data."""
