"""Ore recovery and dilution forecasts from a fitted two-zone model.

Pure modules (numpy/scipy): ``geometry`` (the ore section file, validated), ``areas``
(areas of the IEZ of a drawn quantity and of its ore part, by levels), ``curve``
(recovery, dilution, waste fraction, dilution entry, stop point, bands), ``defaults``
(each scheme's documented default geometry), ``plausibility`` (warnings when a geometry
makes no sense for the fit). See docs/forecast.md.
"""
