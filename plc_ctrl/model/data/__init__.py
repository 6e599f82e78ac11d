"""Data shipped with the model layer (read-only).

``stiffness_comparison.csv``: the paper's Appendix B table (Table ``tab:stiff-compare``).
Only the location is given here; reading happens at the edges (CLI, plots, tests), so the
model layer stays free of I/O.  Parse the text with
:func:`plc_ctrl.model.stiffness.parse_comparison_csv`.
"""
from importlib import resources


def comparison_table_resource():
    """A Traversable for stiffness_comparison.csv (call ``.read_text()`` on it)."""
    return resources.files(__name__).joinpath("stiffness_comparison.csv")
