"""``edge.pipeline.filterpy_lite``: filterpy's own filter without scipy in the edge process."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edge.pipeline import filterpy_lite

REPO = Path(__file__).resolve().parents[3]

_PROBE = """
import sys
from edge.pipeline import RangePipeline, filterpy_lite
from edge.protocols import Frame, RawRange
from shared.config import parse_site
from tools.virtual_tag import site_toml
p = RangePipeline(parse_site(site_toml()))
for i in range(50):
    frame = Frame("dwm1001-lec", (RawRange("022E", 5.0 + 0.01 * i),))
    p.process(1_000_000_000 + i * 100_000_000, frame)
kf = filterpy_lite.KalmanFilter(dim_x=2, dim_z=1)
print(filterpy_lite.loaded_lite, "scipy" in sys.modules, type(kf).__module__,
      sorted(m for m in sys.modules if m.startswith("filterpy")))
"""


def test_the_edge_pipeline_runs_without_importing_scipy() -> None:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split(maxsplit=3)
    assert out[:3] == ["True", "False", "filterpy.kalman.kalman_filter"], out
    assert out[3].strip() == "[]", "no stand-in package is left in sys.modules"


@pytest.mark.parametrize(
    "blocks",
    [([[1.0, 2.0], [3.0, 4.0]],), ([[1.0]], [[2.0, 3.0]], 5.0), ([[1, 2]], [[0.5], [1.5]])],
)
def test_block_diag_matches_scipy(blocks: tuple[object, ...]) -> None:
    from scipy.linalg import block_diag

    got = filterpy_lite._block_diag(*blocks)
    ref = block_diag(*blocks)
    assert got.dtype == ref.dtype
    np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("dim", [2, 3, 4])
@pytest.mark.parametrize("block_size", [1, 3])
@pytest.mark.parametrize("order_by_dim", [True, False])
def test_lite_q_matches_filterpy(dim: int, block_size: int, order_by_dim: bool) -> None:
    from filterpy.common import Q_discrete_white_noise as q_real

    _, q_lite = filterpy_lite._load_lite()
    kw = {"dim": dim, "dt": 0.13, "var": 2.5, "block_size": block_size}
    kw["order_by_dim"] = order_by_dim
    np.testing.assert_array_equal(q_lite(**kw), q_real(**kw))
    import filterpy.kalman

    assert hasattr(filterpy.kalman, "UnscentedKalmanFilter"), "the real package is untouched"
