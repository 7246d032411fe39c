"""Figures: each function takes its data (documents, frames) and an optional ``ax`` or
``fig``, draws on matplotlib's object API in seaborn's style (no pyplot, the backend left
alone) and returns the :class:`matplotlib.figure.Figure`."""
