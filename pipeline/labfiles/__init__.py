"""The lab's test folders: the format's reader, plausibility warnings, and simulated folders."""
