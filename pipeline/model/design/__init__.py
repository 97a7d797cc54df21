"""Experiment design: the expected information of the default fit, predicted standard errors, layout files, and proposals for the next experiment (pure)."""
