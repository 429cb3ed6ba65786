"""Presentation of runs: summary metrics, matplotlib figures, the HTML report, the 3D
animation.

Modules: `metrics` (the summary record of a run), `figures` (matplotlib), `animate` (the 3D
animation page), `html` (a study's report.html), `assets` (reads the pages' JavaScript and
CSS, which live as files in static/)."""
