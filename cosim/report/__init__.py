"""Presentation of runs: summary metrics, matplotlib figures, the HTML report, the 3D
animation."""
