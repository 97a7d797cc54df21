"""The floor every layer stands on: names, units, errors, provenance, temporary files, Ctrl-C."""
