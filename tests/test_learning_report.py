"""The learning benchmark's scoring: rliable's IQM and its bootstrap interval, and the run layout it reads."""

import numpy as np
import pytest

from benchmarks.learning import PROTOCOLS, iqm_with_ci, points, run_folder, table_rows


def test_iqm_is_the_mean_of_the_middle_half_with_an_interval_around_it():
    scores = np.arange(1.0, 9.0)  # IQM of 1..8: the mean of 3, 4, 5, 6
    iqm, low, high = iqm_with_ci(scores, reps=2000)
    assert iqm == pytest.approx(4.5)
    assert low < 4.5 < high and 1.0 <= low and high <= 8.0
    # A single outlier barely moves the IQM
    assert iqm_with_ci(np.append(scores[:-1], 1e6), reps=200)[0] == pytest.approx(4.5)


def test_every_protocol_names_rows_the_report_can_find():
    for name, spec in PROTOCOLS.items():
        for source, row, line in table_rows(name):
            assert row in PROTOCOLS[source].rows and PROTOCOLS[source].env == spec.env
            assert line.algo in ("dsac", "sac", "tqc")
        assert max(spec.budgets) == spec.n_timesteps and all(b % spec.eval_freq == 0 for b in spec.budgets)


def test_runs_are_ordered_seed_by_seed_in_their_own_folders(tmp_path):
    todo = points(["idp"], None, None)
    assert todo[:3] == [("idp", "dsac", 0), ("idp", "sac", 0), ("idp", "tqc", 0)] and len(todo) == 15
    folder = run_folder(tmp_path, "idp", "tqc", 3)
    assert folder == tmp_path / "idp" / "InvertedDoublePendulum-v4" / "tqc" / "seed3" / "tqc" / "InvertedDoublePendulum-v4_1"
