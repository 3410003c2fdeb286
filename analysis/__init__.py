"""Report tools: tables, paired comparisons, figures and TensorBoard readers over results files (``python -m analysis.compare``, ``python -m analysis.fig4``, ...)."""
