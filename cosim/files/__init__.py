"""Files and figures: result writers, plots, the report, generated docs."""
