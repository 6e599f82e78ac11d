import numpy as np
import pytest

pytest.importorskip("matplotlib")

from plc_ctrl.commands import plots
from plc_ctrl.model import ChainGeometry, stiffness as st
from plc_ctrl.model.data import comparison_table_resource

pytestmark = pytest.mark.slow  # (make test-fast leaves these out)


def test_plots_write_pngs(tmp_path):
    g = ChainGeometry.paper_arm(1)
    table = st.parse_comparison_csv(comparison_table_resource().read_text())
    files = [
        plots.plot_normalized_scatter(table, tmp_path / "n.png"),
        plots.plot_torsion(g, tmp_path / "t.png"),
        plots.plot_force_deflection(g, tmp_path / "f.png"),
        plots.plot_anisotropy(ChainGeometry.paper_arm(2), [np.zeros(2)], tmp_path / "a.png"),
    ]
    for f in files:
        with open(f, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
