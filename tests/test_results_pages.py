"""The results pages of benchmarks/learning.py: budgets with 6 envs, the claims' verdicts, cost and controller tables,
pages from the archive alone; and grid_point's trace, which they read, across a resume."""

import itertools
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import benchmarks.learning as learning
from benchmarks.learning import ROOT, Claim, at_budget


@pytest.fixture
def archive(tmp_path, monkeypatch):
    """
    An empty archive in a temporary folder, and a writer of its records (one per finished run). The bootstrap
    draws 300 resamples instead of 5 000 (the intervals here are far apart or far overlapping).
    """
    monkeypatch.setattr(learning, "ARCHIVE", tmp_path / "archive")
    bootstrap = learning.iqm_with_ci
    monkeypatch.setattr(learning, "iqm_with_ci", lambda scores, reps=5000, seed=0: bootstrap(scores, min(reps, 300), seed))

    def write(protocol, row, seed, returns, trace=None, steps=None, commit="test", processes=None):
        spec = learning.PROTOCOLS[protocol]
        steps = steps if steps is not None else [spec.eval_freq * (i + 1) for i in range(len(returns))]
        record = dict(protocol=protocol, env=spec.env, row=row, seed=seed, commit=commit, timesteps=list(steps))
        record.update(results=[[float(r)] * 2 for r in returns], ep_lengths=[[1, 1] for _ in returns])
        if trace is not None:
            record["trace"] = trace
        if processes is not None:
            record["processes"] = processes
        path = learning.archive_file(protocol, row, seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record))

    return write


def test_an_evaluation_of_six_envs_counts_at_the_budget_it_lands_next_to():
    # rl-zoo3 evaluates every 25 000 // 6 = 4 166 rollout steps of 6 envs: at 24 996, 49 992, ..., 499 920
    steps = np.arange(1, 21) * 4166 * 6
    assert at_budget(steps, 25_000, 25_000) == 0
    assert at_budget(steps, 500_000, 25_000) == 19
    assert at_budget(steps, 512_500, 25_000) is None  # half an evaluation away is no evaluation of that budget
    assert at_budget(np.arange(1, 11) * 1000, 6000, 1000) == 5  # one env: exact
    assert at_budget(steps, 10_000, 25_000) is None  # before the first evaluation
    # The shortfall adds up, 4 steps an evaluation: 2 000 000 steps' evaluation lands 320 steps early and still counts
    long = np.arange(1, 81) * 4166 * 6
    assert 2_000_000 - long[-1] == 320 and at_budget(long, 2_000_000, 25_000) == 79
    assert at_budget(long, 1_000_000, 25_000) == 39


def test_a_claim_is_reproduced_only_when_the_intervals_separate(archive):
    claim = Claim("adaptive beats the baseline", "paper-swimmer", "exp-adaptive", "dsac-t")
    low, high = [30.0, 32.0, 35.0, 31.0], [140.0, 150.0, 155.0, 148.0]
    for seed in range(4):
        archive("paper-swimmer", "dsac-t", seed, [low[seed]] * 40)
    assert learning.verdict(None, claim)[3] == "in progress (a: 0 of 4 seeds finished, b: 4 of 4)"
    for seed in range(4):
        archive("paper-swimmer", "exp-adaptive", seed, [high[seed]] * 40)
    a, b, beats, verdict = learning.verdict(None, claim)
    assert verdict == "reproduced" and a.startswith("149 [") and b.startswith("32 [") and beats == "1.00"
    for seed in range(4):
        archive("paper-swimmer", "exp-adaptive", seed, [low[seed] - 20] * 40)
    assert learning.verdict(None, claim)[2:] == ("0.00", "not reproduced at this budget")
    for seed in range(4):
        archive("paper-swimmer", "exp-adaptive", seed, [low[(seed + 1) % 4] + 0.5] * 40)
    assert learning.verdict(None, claim)[3] == "inconclusive (intervals overlap)"


def test_the_cost_table_reads_cpu_hours_from_the_trace(archive):
    # 0.043 CPU seconds per env step; the return first reaches 2000 at the 6th evaluation, 150 000 steps
    trace = [dict(step=s, cpu_seconds=s * 0.043, alpha=0.1) for s in range(25_000, 250_001, 25_000)]
    for seed in range(3):
        archive("humanoid", "dsac", seed, [400, 900, 1500, 1800, 1900, 2100 + seed, 2400, 2500, 2600, 2700], trace)
    table = learning.cost_table(None, "humanoid")
    line = next(line for line in table.splitlines() if line.startswith("| dsac |"))
    # 250 000 * 0.043 s = 2.99 h, 1 / 0.043 = 23.3 steps per second, 150 000 * 0.043 s = 1.79 h
    assert line == "| dsac | 2.99 [2.99, 2.99] | 23.3 | 1.79 (3 of 3) | 150,000 | 3 |"
    assert not any(line.startswith("| sac |") for line in table.splitlines())  # no run, no line
    assert "CPUs" not in table  # these runs' traces record no processes (as those written before they did)


def test_the_cost_to_a_return_counts_a_seed_that_never_got_there(archive):
    # Seeds 0 and 1 reach 2000 at 50 000 and 100 000 steps; seed 2 never does. Over the three seeds the median is
    # seed 1's (100 000 steps), not the mean of the two that got there (75 000)
    trace = [dict(step=s, cpu_seconds=s * 0.04, alpha=0.1) for s in range(25_000, 250_001, 25_000)]
    archive("humanoid", "sac", 0, [900, 2100] + [2500] * 8, trace)
    archive("humanoid", "sac", 1, [900, 1000, 1500, 2100] + [2500] * 6, trace)
    archive("humanoid", "sac", 2, [900] * 10, trace)
    line = next(line for line in learning.cost_table(None, "humanoid").splitlines() if line.startswith("| sac |"))
    assert line == "| sac | 2.78 [2.78, 2.78] | 25.0 | 1.11 (2 of 3) | 100,000 | 3 |"
    # Two of three never: the median is a miss
    archive("humanoid", "sac", 1, [900] * 10, trace)
    line = next(line for line in learning.cost_table(None, "humanoid").splitlines() if line.startswith("| sac |"))
    assert line == "| sac | 2.78 [2.78, 2.78] | 25.0 | - (1 of 3) | - | 3 |"


def test_a_score_that_is_not_a_finite_return_stops_the_report():
    with pytest.raises(ValueError, match="scores must be finite returns"):
        learning.iqm_with_ci(np.array([100.0, np.nan, 120.0]))


def test_the_cost_table_names_each_cpu_the_runs_trained_on(archive):
    trace = [dict(step=250_000, cpu_seconds=10_000.0, alpha=0.1)]
    zen2, zen4 = (dict(cpu=f"AMD EPYC (family {family}, model 1)", capability=capability, torch="2.13.0+cpu")
                  for family, capability in ((23, "AVX2"), (25, "AVX512")))  # fmt: skip
    archive("humanoid", "dsac", 0, [1000] * 10, trace, processes=[dict(step=0, **zen4)])
    # resumed twice, once on another CPU: counted once under each
    resumed = [dict(step=step, **cpu) for step, cpu in ((0, zen4), (10, zen2), (20, zen2))]
    archive("humanoid", "dsac", 1, [1000] * 10, trace, processes=resumed)
    archive("humanoid", "sac", 0, [1000] * 10, trace)  # recorded none: not counted
    assert learning.cost_table(None, "humanoid").splitlines()[-1] == (
        "The runs' CPUs (as grid_point recorded each process): AMD EPYC (family 23, model 1), AVX2, torch 2.13.0+cpu:"
        " 1 run; AMD EPYC (family 25, model 1), AVX512, torch 2.13.0+cpu: 2 runs."
    )


def test_the_trace_table_says_when_the_controller_settled_at_its_clamp(archive):
    # alpha halves each epoch from 0.2 until it reaches alpha_min (1e-4) at 11 000 steps, then stays there
    steps = list(range(1000, 500_001, 1000))
    alphas = [max(0.2 * 0.5 ** (i + 1), 1e-4) for i in range(len(steps))]
    trace = [dict(step=s, cpu_seconds=s / 100, alpha=a, epoch=i + 1, V=0.9, in_band=False) for i, (s, a) in
             enumerate(zip(steps, alphas, strict=True))]  # fmt: skip
    archive("paper-humanoid", "exp-adaptive", 0, [100.0] * 20, trace, steps=[int(s) for s in np.arange(1, 21) * 24_996])
    table = learning.trace_table(None, "paper-humanoid")
    line = next(line for line in table.splitlines() if line.startswith("| exp-adaptive | 0 |"))
    assert line == "| exp-adaptive | 0 | 0.0001 / 0.0001 / 0.0001 | 500 | 0% / 0% | 100% | 11,000 |"
    assert learning.plot_traces(None, "paper-humanoid", archive_png := learning.ARCHIVE / "alpha.png")
    assert archive_png.stat().st_size > 10_000
    assert table.splitlines()[-1] == (
        "One record per 1,000 env steps or so (the median spacing of grid_point's trace, about one per controller"
        " epoch); a clamp is alpha_min = 0.0001 or alpha_max = 1."
    )


def test_the_trace_table_counts_a_clamp_at_the_rows_own_alpha_min(archive, monkeypatch):
    # controller-pendulum's exp-adaptive-alpha-min-0.01 row: alpha pinned at its floor, 0.01, from the first record
    # (its budget, 10 000 steps, ends before ADAPT_CHECK_FROM: here the clamp column counts from step 0)
    monkeypatch.setattr(learning, "ADAPT_CHECK_FROM", 0)
    steps = list(range(1000, 10_001, 1000))
    trace = [dict(step=s, cpu_seconds=s / 100, alpha=0.01, epoch=i + 1, V=0.9, in_band=False) for i, s in enumerate(steps)]
    archive("controller-pendulum", "exp-adaptive-alpha-min-0.01", 0, [-150.0] * 10, trace)
    line = next(line for line in learning.trace_table(None, "controller-pendulum").splitlines() if "| 0 |" in line)
    assert line.split(" | ")[5] == "100%"  # at 1e-4, the default floor, it would read 0%
    assert learning.row_controller("controller-pendulum", "exp-adaptive-alpha-min-0.01")["alpha_min"] == 0.01


def test_a_page_is_written_from_the_archive_alone_and_reads_the_same_on_a_rerun(archive, tmp_path):
    for seed in range(4):
        archive("paper-swimmer", "dsac-t", seed, np.linspace(20, 40 + seed, 40))
    first = learning.page_text("paper", tmp_path / "out")
    assert first == learning.page_text("paper", tmp_path / "out")
    assert "**In progress**: 4 of 8 runs of these tables finished" in first and "- exp-adaptive seed 3" in first
    assert "python benchmarks/learning.py report --page paper" in first
    assert (tmp_path / "out" / "learning_paper-swimmer.png").is_file()


def test_the_table_names_the_commit_of_each_rows_runs(archive):
    spec = learning.PROTOCOLS["pendulum"]
    for seed in spec.seeds:
        archive("pendulum", "sac", seed, [-150.0] * 10, commit="6cd72b6" if seed < 5 or seed == 7 else "7355574")
    archive("pendulum", "dsac", 0, [-140.0] * 10)
    lines = learning.report(None, "pendulum", learning.ARCHIVE).splitlines()
    assert next(line for line in lines if line.startswith("| sac |")).endswith(
        f"| {len(spec.seeds)} | 6cd72b6 (seeds 0-4, 7), 7355574 (seeds 5-6, 8-9) |"
    )
    assert next(line for line in lines if line.startswith("| dsac |")).endswith("| 1 | test |")


def test_the_final_window_is_the_evaluations_at_its_budgets(archive):
    # paper-swimmer: 1 000 000 steps, a window of the evaluations at 950 000, 975 000 and 1 000 000
    archive("paper-swimmer", "dsac-t", 0, [10.0] * 37 + [30.0, 40.0, 50.0])
    assert learning.final_scores(None, "paper-swimmer", "dsac-t") == pytest.approx([40.0])
    # a run archived with its evaluations stopping at 975 000 steps has no window: an error, not the mean of others
    archive("paper-swimmer", "dsac-t", 1, [10.0] * 39)
    with pytest.raises(ValueError, match=r"dsac-t seed 1: no evaluation at 1,000,000 steps \(its last is at 975,000\)"):
        learning.final_scores(None, "paper-swimmer", "dsac-t")


def test_a_resumed_run_keeps_its_cpu_seconds_and_every_training_episode(tmp_path):
    """grid_point's trace continues from the checkpoint: no step counted twice, every episode once."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    command = [
        sys.executable, "-m", "zoo_scripts.grid_point", "--env", "Pendulum-v1", "--variant", "dsac", "--algo",
        "dsac", "--seed", "0", "-f", str(tmp_path), "--eval-freq", "200", "--eval-episodes", "1",
        "--checkpoint-freq", "400", "--trace-freq", "100", "--hyperparams-json", json.dumps(dict(learning_starts=100)),
    ]  # fmt: skip
    subprocess.run([*command, "-n", "600"], check=True, env=env, capture_output=True)
    run = tmp_path / "Pendulum-v1" / "dsac" / "seed0" / "dsac" / "Pendulum-v1_1"
    assert json.loads((run / "checkpoint" / "trace.json").read_text())["records"][-1]["step"] == 400
    subprocess.run([*command, "-n", "1000"], check=True, env=env, capture_output=True)
    trace = json.loads((run / "trace.json").read_text())
    steps = [r["step"] for r in trace["records"]]
    assert steps == list(range(100, 1001, 100))  # the steps 401-600 of the first process are not counted twice
    cpu = [r["cpu_seconds"] for r in trace["records"]]
    assert all(b >= a for a, b in itertools.pairwise(cpu)) and cpu[-1] > 0
    assert trace["train_episodes"]["end_step"] == [200, 400, 600, 800, 1000]  # Pendulum's episodes: 200 steps
    assert len(trace["train_episodes"]["returns"]) == 5
    assert 0 < trace["records"][-1]["alpha"] < 1  # alpha learned from 1.0
    # each process, with the step it began at; the second began at the checkpoint, not where the first stopped
    from zoo_scripts.grid_point import machine
    from zoo_scripts.runner import code_commit

    this = dict(**machine(), commit=code_commit())  # the archive's label (collect takes it from here)
    assert trace["processes"] == [dict(step=0, **this), dict(step=400, **this)]
