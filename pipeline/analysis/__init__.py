"""One scheme's analysis, pure: fits, flow laws compared, the held-out check, experimental IEZ and agreement."""
