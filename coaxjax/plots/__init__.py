"""Figures (matplotlib, Agg backend), one module per study; files are saved via
`coaxjax.results.save_figure` so every write is atomic."""

import matplotlib

matplotlib.use("Agg")
