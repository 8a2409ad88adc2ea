"""
Learning benchmark: DSAC next to SB3 SAC and sb3-contrib TQC at equal env steps, each with its
rl-zoo3 preset, scored with rliable (interquartile mean, 95 % stratified-bootstrap CIs).

    python benchmarks/learning.py run --protocols ablation-pendulum --workers 2 -f logs/learning
    python benchmarks/learning.py report --protocols ablation-pendulum -f logs/learning -o docs/results
    python benchmarks/learning.py list --protocols hopper -f logs/learning   # where each run stands

A protocol is one env, a budget, a seed list, an evaluation cadence and its rows (an rl-zoo3
algorithm plus hyperparameter overrides on top of its preset). Every (row, seed) is one run of
``python -m zoo_scripts.grid_point`` in ``<folder>/<protocol>/<env>/<row>/seed<seed>/<algo>/<env>_1/``
(an ordinary rl-zoo3 run folder: ``evaluations.npz``, monitor CSV, tensorboard, config). ``run``
skips finished runs and resumes interrupted ones from their last checkpoint, so the same command
continues a grid after a reboot (``pkill -USR1 -f zoo_scripts.grid_point`` before a planned stop
checkpoints every running run at its next rollout start); runs start seed by seed, so a partial grid is
balanced across rows.
The runs are those of ``zoo_scripts/runner.py``, the grid's runner: ``--workers`` threads take them from
its queue, which ``--storage``, ``--study-name`` and ``--join`` share across machines
(``docs/guides/cluster.md``). Evaluation is rl-zoo3's: deterministic actions on a separate env, every
``eval_freq`` env steps.

A finished run's evaluations are also kept in the repository, in
``docs/results/learning_runs/<protocol>/<env>/<row>/seed<seed>.json`` (steps, per-episode returns,
the training episodes' end steps and returns, DSAC's critics' return mean and std over the run from its
tensorboard log, and the commit it ran on, which grid_point records; ``collect`` copies the finished runs of a
folder there (``--commit`` labels those whose traces recorded no commit), and
``--prune-checkpoints`` then removes their checkpoints). ``report`` and ``run`` read that archive too: a run
found there counts as finished, so losing ``logs/`` loses no result. A run whose settings are those of another
protocol's row is archived under both names (its JSON's ``archived_from`` names the first).

On the MuJoCo protocols (``final_window``) the report also scores each seed by its mean over the
last evaluations and by its training episodes over the same span: one evaluation of 10 episodes
swings a lot there (a Hopper policy that falls at once scores 10 after 800 five thousand steps before).

DSAC rows read ``hyperparams/dsac.yml``; SAC and TQC rows read rl-zoo3's own presets, through
``benchmarks/hyperparams/`` for the envs rl-zoo3 has no entry for (see the files).
"""

import argparse
import collections
import functools
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run as ``python benchmarks/learning.py``: the repository's zoo_scripts
    sys.path.insert(0, str(ROOT))

from zoo_scripts.grid import VARIANTS  # noqa: E402
from zoo_scripts.runner import (  # noqa: E402
    Run,
    RunFailed,
    add_queue_arguments,
    checkpoint_swap,
    code_commit,
    run_queue,
    with_repository_on_path,
)
from zoo_scripts.tb_scalars import run_scalars  # noqa: E402

#: The finished runs' evaluations, committed (see the module docstring)
ARCHIVE = ROOT / "docs" / "results" / "learning_runs"
#: Presets of SAC and TQC for envs that rl-zoo3's own files lack (rl-zoo3's "mujoco-defaults").
EXTRA_CONFIGS = Path(__file__).resolve().parent / "hyperparams"


@dataclass(frozen=True)
class Row:
    """One line of a protocol: an rl-zoo3 algorithm and overrides on top of its preset."""

    algo: str
    params: dict[str, Any] = field(default_factory=dict)
    #: What the row changes, for the report
    note: str = ""
    #: A preset file of ``benchmarks/hyperparams/`` that replaces the algorithm's own (empty: the algorithm's)
    conf: str = ""


@dataclass(frozen=True)
class Protocol:
    env: str
    n_timesteps: int
    seeds: tuple[int, ...]
    eval_freq: int
    eval_episodes: int
    rows: dict[str, Row]
    #: Budgets (env steps) of the report's tables
    budgets: tuple[int, ...]
    checkpoint_freq: int = 25_000
    #: ``(protocol, row)`` of other protocols that the report shows next to this one's (same env and cadence)
    compare_with: tuple[tuple[str, str], ...] = ()
    #: Also score each seed by the mean of its last this many evaluations (one evaluation of a few
    #: episodes swings a lot on MuJoCo tasks); 1: no such column
    final_window: int = 1
    #: Protocols that run the same rows with the same settings on other seeds: the report adds a table of each row
    #: with the seeds of all of them pooled
    pooled_with: tuple[str, ...] = ()
    #: The report's cost table gives the CPU hours each seed took to first evaluate at this return (None: no column)
    cost_target: float | None = None

    @property
    def final_window_start(self) -> int:
        """The env step of the first of the last ``final_window`` evaluations."""
        return self.n_timesteps - (self.final_window - 1) * self.eval_freq


SAC = Row("sac", note="SB3 SAC, rl-zoo3 preset")
#: DSAC-T's activation, and its networks (DSAC's class default until humanoid-nets decided for SAC's; the MuJoCo preset
#: had them until ablation-hopper measured SAC's)
DSAC_T_ACTIVATION = "GELU"
DSAC_T_NETS: dict[str, Any] = dict(policy_kwargs=f"dict(net_arch=[256, 256, 256], activation_fn=nn.{DSAC_T_ACTIVATION})")
#: The preset file of the rows that run ``DSAC("MlpPolicy", env)`` with the class defaults of their commit
CLASS_DEFAULTS = "dsac_class_defaults.yml"

#: DSAC's Pendulum preset as it was before the learning-speed fix, every suspect pinned
BEFORE: dict[str, Any] = dict(
    learning_rate=1e-3,
    ent_coef="auto",
    ent_coef_learning_rate=3e-4,
    policy_delay=2,
    learning_starts=100,
    **DSAC_T_NETS,
)
TQC = Row("tqc", note="sb3-contrib TQC, rl-zoo3 preset")
#: The MuJoCo tasks' learning benchmark: each algorithm with its rl-zoo3 preset
MUJOCO_ROWS: dict[str, Row] = {"dsac": Row("dsac", note="DSAC, rl-zoo3 preset"), "sac": SAC, "tqc": TQC}
#: ... and DSAC on the MuJoCo preset's nets before 2026-12-16, whose runs these rows keep
WITH_DSAC_T_NETS: dict[str, Row] = {
    **MUJOCO_ROWS,
    "dsac-t-nets": Row("dsac", DSAC_T_NETS, "DSAC with DSAC-T's 3 x 256 GELU nets (the MuJoCo preset's until 2026-12-16)"),
}

#: Pendulum-v1's env, budget, seeds and evaluation cadence: shared by the protocols that show each other's rows
PENDULUM: dict[str, Any] = dict(env="Pendulum-v1", n_timesteps=10_000, seeds=tuple(range(10)), eval_freq=1000, eval_episodes=5)

#: The exponential variance-adaptive controller of the pendulum protocol (band [0.05, 0.5], alpha_min 1e-4)
EXP_ADAPTIVE: dict[str, Any] = dict(
    kind="exponential_adaptive", beta=1.0, initial_alpha=0.2, variance_source="critic_loss", variance_scale="relative"
)

#: Hopper-v4's env, budget, seeds, cadence and budgets: shared by its learning benchmark and its ablation
HOPPER: dict[str, Any] = dict(
    env="Hopper-v4",
    n_timesteps=100_000,
    seeds=tuple(range(5)),
    eval_freq=5000,
    eval_episodes=10,
    budgets=(50_000, 75_000, 100_000),
    final_window=3,
)

#: InvertedDoublePendulum-v4's env, budget, seeds and cadence: shared by its learning benchmark and the critic-loss rows
IDP: dict[str, Any] = dict(
    env="InvertedDoublePendulum-v4",
    n_timesteps=50_000,
    seeds=tuple(range(5)),
    eval_freq=5000,
    eval_episodes=10,
    budgets=(20_000, 30_000, 50_000),
    final_window=3,
)
#: The July-2025 critic loss switched alone on a preset (the evidence, with ablation-hopper's and humanoid-critic's
#: rows, for the critic-loss default)
LOSS_2025_ROWS: dict[str, Row] = {
    "dsac-loss-2025": Row("dsac", {"critic_loss": "dsac-t-2025"}, "DSAC, rl-zoo3 preset, the July-2025 critic loss")
}

#: The paper's Table 2 preset of ``hyperparams/dsac.yml`` (6 envs, one update per rollout step of all six) as shipped,
#: with its exponential variance-adaptive controller, and the DSAC-T baseline (the same preset, no controller)
PAPER_ROWS: dict[str, Row] = {
    "dsac-t": Row("dsac", dict(callback=None), "DSAC-T baseline: the Table 2 preset without its controller (auto alpha)"),
    "exp-adaptive": Row("dsac", note="the Table 2 preset as shipped: exponential variance-adaptive alpha"),
}
#: Issue 26, item 5 (after items 1-4): the paper's linear variance-adaptive rule on the same preset (the grid's
#: lin-adaptive variant), in protocols of their own so that the runs of items 1-4 go first
LINEAR_ROWS: dict[str, Row] = {
    "lin-adaptive": Row("dsac", VARIANTS["lin-adaptive"]["params"], "the Table 2 preset, linear variance-adaptive alpha")
}
#: The paper protocols' evaluation and checkpoint cadence (env steps; with 6 envs the k-th evaluation lands 4 k steps
#: early, at k * 6 * (25 000 // 6): 499 920 for 500 000, 999 840 for 1e6; :func:`at_budget` matches them)
PAPER_CADENCE: dict[str, Any] = dict(eval_freq=25_000, eval_episodes=10, final_window=3, seeds=tuple(range(4)))
#: The paper tasks' env, budget and cadence: shared by the Table 2 rows' protocols and the linear rule's
PAPER_HUMANOID: dict[str, Any] = dict(
    env="Humanoid-v4", n_timesteps=500_000, budgets=(100_000, 250_000, 500_000), cost_target=1000, **PAPER_CADENCE
)
PAPER_SWIMMER: dict[str, Any] = dict(
    env="Swimmer-v4", n_timesteps=1_000_000, budgets=(250_000, 500_000, 1_000_000), cost_target=50, **PAPER_CADENCE
)
#: Humanoid-v4 at one update per env step: shared by the used-by line's protocol and the rows that change one of
#: its class defaults
HUMANOID: dict[str, Any] = dict(
    env="Humanoid-v4",
    n_timesteps=250_000,
    seeds=tuple(range(3)),
    eval_freq=25_000,
    eval_episodes=10,
    budgets=(100_000, 175_000, 250_000),
    final_window=3,
    cost_target=2000,
)
#: ... and the used-by line's rows, which those protocols' reports show next to theirs
HUMANOID_ROWS: tuple[tuple[str, str], ...] = (("humanoid", "dsac"), ("humanoid", "sac"), ("humanoid", "tqc"))

#: Issue 26, item 4: an Optuna study through rl-zoo3 (`-optimize`, the `dsac` sampler, TPE, the median pruner), two
#: workers sharing one journal storage; its result is kept in :data:`STUDY_FILE`, whose best trial the
#: `tuning-pendulum` protocol replays on seeds the study never used. Cost: about 1 CPU hour for the study.
TUNING: dict[str, Any] = dict(
    env="Pendulum-v1", n_trials=30, n_timesteps=5000, n_evaluations=5, eval_episodes=5, n_startup_trials=10, seed=0
)
#: The study's name in its storage
STUDY_NAME = f"dsac-{TUNING['env']}"
#: The study's trials and its best trial's settings as DSAC hyperparameters (written by ``tune``)
STUDY_FILE = ROOT / "docs" / "results" / "tuning_pendulum.json"


def tuned_rows() -> dict[str, Row]:
    """The ``dsac-tuned`` row: the best trial of :data:`STUDY_FILE` on top of the preset (none before the study)."""
    if not STUDY_FILE.is_file():
        return {}
    study = json.loads(STUDY_FILE.read_text())
    best = study["best_trial"]
    note = f"the study's best trial (#{best['number']}, {best['value']:.1f} in the study) on top of the preset"
    params = dict(study["best_hyperparams"])
    nets = params.get("policy_kwargs")
    if isinstance(nets, dict) and "activation_fn" not in nets:
        # The trials named their widths and built DSAC's default activation, which the study recorded (a study
        # that recorded none ran while it was DSAC-T's): the replay builds the same
        activation = study.get("activation_fn", DSAC_T_ACTIVATION)
        named = ", ".join(f"{name}={value!r}" for name, value in nets.items())
        params["policy_kwargs"] = f"dict({named}, activation_fn=nn.{activation})"
    return {"dsac-tuned": Row("dsac", params, note)}


PROTOCOLS: dict[str, Protocol] = {
    # Issue: "each factor switched alone", against the DSAC settings before the fix
    "ablation-pendulum": Protocol(
        **PENDULUM,
        budgets=(2000, 4000, 6000, 8000, 10_000),
        # DSAC after the fix, SAC and TQC: the same runs as the learning benchmark's
        compare_with=(("pendulum", "dsac"), ("pendulum", "sac"), ("pendulum", "tqc")),
        rows={
            "dsac-before": Row(
                "dsac", BEFORE, "DSAC as it was (alpha lr 3e-4, delay 2, alpha from 1, 3 x 256 GELU, warm-up 100)"
            ),
            "alpha-lr": Row("dsac", {**BEFORE, "ent_coef_learning_rate": 1e-3}, "alpha lr 3e-4 -> 1e-3 (= lr)"),
            "no-delay": Row("dsac", {**BEFORE, "policy_delay": 1}, "policy_delay 2 -> 1 (actor, alpha and target every step)"),
            "alpha-init-0.1": Row("dsac", {**BEFORE, "ent_coef": "auto_0.1"}, "alpha starts at 0.1 instead of 1"),
            "relu-2x256": Row(
                "dsac",
                {**BEFORE, "policy_kwargs": "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"},
                "nets 3 x 256 GELU -> 2 x 256 ReLU",
            ),
            "lr-1e-4": Row("dsac", {**BEFORE, "learning_rate": 1e-4}, "lr 1e-3 -> 1e-4 (the plain-API default)"),
            "warmup-1000": Row("dsac", {**BEFORE, "learning_starts": 1000}, "warm-up 100 -> 1000 steps"),
        },
    ),
    "pendulum": Protocol(
        **PENDULUM,
        budgets=(2000, 4000, 6000, 10_000),
        # The same controller with V over its peak so far: it adapts here where the relative scale ratchets
        compare_with=(("controller-pendulum", "exp-adaptive-peak"),),
        rows={
            "dsac": Row("dsac", note="DSAC (Gaussian critic), rl-zoo3 preset"),
            "dsac-quantile": Row("dsac", dict(critic_type="quantile"), "DSAC (quantile critic)"),
            "sac": SAC,
            "tqc": TQC,
            "dsac-exp-adaptive": Row(
                "dsac",
                dict(alpha_controller=EXP_ADAPTIVE),
                "DSAC, exponential variance-adaptive controller (the grid's exp-adaptive: critic loss, relative scale)",
            ),
        },
    ),
    # The pendulum row's controller drives alpha to 2e-4 and dips late (docs/results/exp_adaptive_pendulum.md)
    "controller-pendulum": Protocol(
        **PENDULUM,
        budgets=(2000, 4000, 6000, 8000, 10_000),
        compare_with=(("pendulum", "dsac"), ("pendulum", "dsac-exp-adaptive")),
        rows={
            "exp-adaptive-beta-0.1": Row(
                "dsac", dict(alpha_controller={**EXP_ADAPTIVE, "beta": 0.1}), "exponential adaptive, gain beta 1 -> 0.1"
            ),
            "exp-adaptive-beta-0.1-band-1": Row(
                "dsac",
                dict(alpha_controller={**EXP_ADAPTIVE, "beta": 0.1, "v_high": 1.0}),
                "exponential adaptive, beta 0.1 and band [0.05, 1] (V of the settled critic is 0.5-0.9)",
            ),
            "exp-adaptive-alpha-min-0.01": Row(
                "dsac",
                dict(alpha_controller={**EXP_ADAPTIVE, "alpha_min": 0.01}),
                "exponential adaptive, alpha_min 1e-4 -> 0.01",
            ),
            # The first epoch's V_0 varies 35x over seeds (19-650) and the settled V is 4-36 of it
            "exp-adaptive-peak": Row(
                "dsac",
                dict(alpha_controller={**EXP_ADAPTIVE, "variance_scale": "peak"}),
                "exponential adaptive, V over its peak so far instead of over the first epoch's",
            ),
        },
    ),
    # Reduced precision (matmul_precision="medium") against float32: the same runs as pendulum's DSAC row
    "precision-pendulum": Protocol(
        **PENDULUM,
        budgets=(2000, 4000, 6000, 10_000),
        compare_with=(("pendulum", "dsac"),),
        rows={"dsac-medium": Row("dsac", dict(matmul_precision="medium"), "DSAC, update matmuls at precision 'medium'")},
    ),
    # critic_loss="dsac-t-2025" on the Pendulum and InvertedDoublePendulum presets, next to their DSAC, SAC and TQC
    # rows. Cost on an AMD EPYC (Zen 2): 6.3 CPU minutes a Pendulum run (measured, 10 runs); an IDP run, estimated
    # from its 40 000 updates, ~25 (the page gives the measured CPU time of every run)
    "critic-loss-pendulum": Protocol(
        **PENDULUM,
        budgets=(2000, 4000, 6000, 10_000),
        compare_with=(("pendulum", "dsac"), ("pendulum", "sac"), ("pendulum", "tqc")),
        rows=LOSS_2025_ROWS,
    ),
    "critic-loss-idp": Protocol(**IDP, compare_with=(("idp", "dsac"), ("idp", "sac"), ("idp", "tqc")), rows=LOSS_2025_ROWS),
    # update_order="reference" (DSAC-T's order, opt-in) next to the default order
    "order-pendulum": Protocol(
        **PENDULUM,
        budgets=(2000, 4000, 6000, 10_000),
        compare_with=(("pendulum", "dsac"),),
        rows={
            "dsac-reference": Row(
                "dsac", dict(update_order="reference"), "DSAC, update_order='reference' (both losses before the steps)"
            )
        },
    ),
    "idp": Protocol(**IDP, rows=WITH_DSAC_T_NETS),
    # Seeds 0-4 of the dsac row are ablation-hopper's relu-2x256 runs (the same settings: the preset took that row's
    # nets), archived under both names; dsac-t-nets holds the runs of the preset before
    "hopper": Protocol(**HOPPER, rows=WITH_DSAC_T_NETS),
    # The preset's nets were chosen on hopper's seeds: the same three rows on five other seeds
    "hopper-heldout": Protocol(
        **{**HOPPER, "seeds": tuple(range(5, 10))},
        rows=MUJOCO_ROWS,
        pooled_with=("hopper",),
    ),
    # Where DSAC's Hopper preset differed from SAC's and TQC's, each switched alone on that preset (DSAC-T's nets)
    "ablation-hopper": Protocol(
        **HOPPER,
        compare_with=(("hopper", "dsac-t-nets"), ("hopper", "sac"), ("hopper", "tqc")),
        rows={
            "relu-2x256": Row(
                "dsac",
                {"policy_kwargs": "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"},
                "nets 3 x 256 GELU -> 2 x 256 ReLU (SAC's and TQC's; the preset's since 2026-12-16)",
            ),
            "loss-2025": Row(
                "dsac",
                {**DSAC_T_NETS, "critic_loss": "dsac-t-2025"},
                "the July-2025 critic loss (Huber terms, clamped weight)",
            ),
        },
    ),
    # Issue 26, item 1. Cost, from the first runs' traces: 54 ms of CPU per rollout step of 6 envs, evaluations
    # included (the issue measured 78 on a slow day), 83 334 steps: ~1.3 CPU hours a run, ~10 for the protocol (8 runs);
    # the 8 runs took 0.96-1.23 CPU hours each (docs/results/paper.md)
    "paper-humanoid": Protocol(**PAPER_HUMANOID, rows=PAPER_ROWS),
    # Issue 26, item 2. Cost: 47 ms per rollout step of 6 envs, 166 667 steps: ~2.2 CPU hours a run, ~17.4 in all;
    # the first 4 runs took 1.53-1.79 CPU hours each (~35 ms per rollout step)
    "paper-swimmer": Protocol(**PAPER_SWIMMER, rows=PAPER_ROWS),
    # Issue 26, item 5: the linear adaptive rule next to paper-humanoid's and paper-swimmer's rows (~1.3 and ~2 CPU
    # hours a run), and SAC's 2 x 256 ReLU nets next to humanoid's class defaults (they decide DSAC's default nets)
    "paper-humanoid-linear": Protocol(
        **PAPER_HUMANOID,
        rows=LINEAR_ROWS,
        compare_with=(("paper-humanoid", "dsac-t"), ("paper-humanoid", "exp-adaptive")),
    ),
    "paper-swimmer-linear": Protocol(
        **PAPER_SWIMMER,
        rows=LINEAR_ROWS,
        compare_with=(("paper-swimmer", "dsac-t"), ("paper-swimmer", "exp-adaptive")),
    ),
    # Issue 26, item 4: the study's best settings against the preset, on seeds 10-19 (the study's workers run
    # on seeds 0 and 1). Cost: ~20 runs of 2-3 CPU minutes
    "tuning-pendulum": Protocol(
        **{**PENDULUM, "seeds": tuple(range(10, 20))},
        budgets=(2000, 4000, 6000, 10_000),
        rows={"dsac": Row("dsac", note="DSAC, rl-zoo3 preset (the study's starting point)"), **tuned_rows()},
    ),
    # Issue 26, item 3: the used-by line at one update per env step. Cost at 63 (DSAC), 48 (SAC) and 66 (TQC) ms per
    # step: ~4.4, 3.3 and 4.6 CPU hours a run, ~37 for the protocol (9 runs)
    "humanoid": Protocol(
        **HUMANOID,
        rows={
            "dsac": Row(
                "dsac",
                note='DSAC("MlpPolicy", "Humanoid-v4"): the class defaults then, learning_starts 10 000',
                conf=CLASS_DEFAULTS,
            ),
            "sac": SAC,
            "tqc": TQC,
        },
        # The line with today's class defaults, and with the class defaults before the nets were SAC's
        compare_with=(("humanoid-nets", "dsac-relu-2x256"), ("humanoid-critic", "dsac-loss-2025")),
    ),
    # (run with the July-2025 loss as the default: next to humanoid-critic's dsac-loss-2025, the same but the nets).
    # Its row decided the class default nets: today's class defaults, which it names
    "humanoid-nets": Protocol(
        **HUMANOID,
        compare_with=(("humanoid-critic", "dsac-loss-2025"), *HUMANOID_ROWS),
        rows={
            "dsac-relu-2x256": Row(
                "dsac",
                {"policy_kwargs": "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"},
                "today's class defaults: SAC's 2 x 256 ReLU nets (named: it ran while DSAC-T's 3 x 256 GELU were the default)",
                conf=CLASS_DEFAULTS,
            )
        },
    ),
    # After humanoid's dsac seeds 0 and 1 diverged near 50 000 steps (the critics' std and mean ran away, alpha climbed
    # to ~10): the class defaults with one suspect changed per row, the critic loss or the update schedule (DSAC-T's
    # reference and the Table 2 preset: lr 1e-4, alpha's 3e-4, policy delay 2). Cost: ~3.5 and ~3 CPU hours a run (the
    # schedule's delay halves the actor's work), ~20 for the protocol (6 runs)
    "humanoid-critic": Protocol(
        **HUMANOID,
        compare_with=HUMANOID_ROWS,
        rows={
            "dsac-loss-2025": Row(
                "dsac",
                {"critic_loss": "dsac-t-2025"},
                "the class defaults then but the July-2025 critic loss (Huber terms, clamped weight)",
                conf=CLASS_DEFAULTS,
            ),
            "dsac-t-schedule": Row(
                "dsac",
                {"learning_rate": 1e-4, "ent_coef_learning_rate": 3e-4, "policy_delay": 2},
                "the class defaults but DSAC-T's update schedule (lr 1e-4, alpha's 3e-4, policy delay 2)",
                conf=CLASS_DEFAULTS,
            ),
        },
    ),
}

#: DSAC's default critic loss before the July-2025 loss, the DSAC-T paper's
#: (``sb3_dsac.common.gaussian.LEGACY_CRITIC_LOSS``; this module imports no torch)
LEGACY_LOSS: dict[str, Any] = {"critic_loss": "dsac-t"}
#: The protocols whose runs trained with the July-2025 loss as the default: the others' runs trained before it
AFTER_THE_2025_DEFAULT: tuple[str, ...] = ("humanoid-nets",)


def with_pinned(protocol: Protocol, pin: dict[str, Any], note: str, applies: Callable[[Row], bool]) -> Protocol:
    """
    ``protocol`` with ``pin`` on each row that ``applies`` to, and its note saying so (``note``): those rows' archived
    runs trained before a class default changed, and a rerun trains as they did.
    """
    rows = {
        name: replace(row, params={**row.params, **pin}, note=f"{row.note}; {note}") if applies(row) else row
        for name, row in protocol.rows.items()
    }
    return replace(protocol, rows=rows)


def leaves_the_loss_to_the_default(row: Row) -> bool:
    """A DSAC row whose Gaussian critic leaves its loss to the default."""
    return row.algo == "dsac" and "critic_loss" not in row.params and row.params.get("critic_type", "gaussian") == "gaussian"


#: The protocols whose runs trained with SAC's nets as the class default: the others' trained before it
AFTER_THE_SAC_NETS_DEFAULT: tuple[str, ...] = ()


def leaves_the_nets_to_the_default(row: Row) -> bool:
    """
    A row of :data:`CLASS_DEFAULTS` that names no nets (the other DSAC rows' presets name theirs; Pendulum-v1's those
    it was measured with).
    """
    return row.conf == CLASS_DEFAULTS and "policy_kwargs" not in row.params


PROTOCOLS = {
    name: spec
    if name in AFTER_THE_2025_DEFAULT
    else with_pinned(spec, LEGACY_LOSS, "the paper's critic loss", leaves_the_loss_to_the_default)
    for name, spec in PROTOCOLS.items()
}
PROTOCOLS = {
    name: spec
    if name in AFTER_THE_SAC_NETS_DEFAULT
    else with_pinned(spec, DSAC_T_NETS, "DSAC-T's 3 x 256 GELU nets (then the default)", leaves_the_nets_to_the_default)
    for name, spec in PROTOCOLS.items()
}


def run_folder(folder: Path, protocol: str, row: str, seed: int) -> Path:
    spec = PROTOCOLS[protocol]
    return folder / protocol / spec.env / row / f"seed{seed}" / spec.rows[row].algo / f"{spec.env}_1"


def point_run(folder: Path, protocol: str, row: str, seed: int) -> Run:
    """The runner's run of one (protocol, row, seed): its folder, its command, its log and its archive record."""
    if protocol not in PROTOCOLS or row not in PROTOCOLS[protocol].rows:
        raise RunFailed(f"{protocol} {row}: no such protocol and row in benchmarks/learning.py")
    spec = PROTOCOLS[protocol]
    command = tuple(point_command(folder, protocol, row, seed))
    return Run(
        f"{protocol}|{row}|{seed}",
        run_folder(folder, protocol, row, seed),
        spec.env,
        spec.n_timesteps,
        command,
        log_name="point.log",
        archive=archive_file(protocol, row, seed),
    )


def point_of(key: str) -> tuple[str, str, int]:
    """``(protocol, row, seed)`` of a run's queue key ``<protocol>|<row>|<seed>``."""
    protocol, row, seed = key.split("|")
    return protocol, row, int(seed)


def has_final_model(folder: Path, protocol: str, row: str, seed: int) -> bool:
    """The run in ``folder`` trained to the end (a truncated final model, of a killed process, does not count)."""
    return point_run(folder, protocol, row, seed).trained


def archive_file(protocol: str, row: str, seed: int) -> Path:
    return ARCHIVE / protocol / PROTOCOLS[protocol].env / row / f"seed{seed}.json"


def is_finished(folder: Path, protocol: str, row: str, seed: int) -> bool:
    """The run ended (its final model is in ``folder``) or its evaluations are in the archive."""
    return point_run(folder, protocol, row, seed).finished


def checkpoint_step(folder: Path, protocol: str, row: str, seed: int) -> int | None:
    """The env step of a run's last checkpoint (``num_timesteps`` in its ``model.zip``), None without one."""
    return point_run(folder, protocol, row, seed).checkpoint_step()


def point_status(folder: Path, protocol: str, row: str, seed: int) -> str:
    """Where one run stands: archived (and on which commit), finished in ``folder``, part-way (how far), or to do."""
    archived = archive_file(protocol, row, seed)
    if archived.is_file():
        record = json.loads(archived.read_text())
        shared = f", the run of {record['archived_from']}" if "archived_from" in record else ""
        return f"finished (archived, commit {record['commit']}{shared})"
    if has_final_model(folder, protocol, row, seed):
        return "finished (not archived yet: collect)"
    return point_run(folder, protocol, row, seed).status()


def run_commit(processes: list[dict[str, Any]], run: str, given: str | None = None) -> str:
    """
    The commit a finished run is archived under, from its trace's ``processes`` (grid_point records each
    process's commit): the one they ran, which ``given`` (``collect --commit``) must be one of; for a run whose
    trace recorded none (written before grid_point did) ``given``, else this checkout's. A run whose processes ran
    on several commits (resumed on other code) needs ``given``: which one labels it is for whoever resumed it to
    say. ``run`` names the run in the errors.
    """
    recorded = list(dict.fromkeys(process["commit"] for process in processes if "commit" in process))
    where = f"{run}: its processes ran on {', '.join(recorded)}"
    if given is not None:
        if recorded and given not in recorded:
            raise RunFailed(f"{where}, not on {given} (--commit)")
        return given
    if len(recorded) > 1:
        raise RunFailed(f"{where}: name the one to archive it under with --commit")
    return recorded[0] if recorded else code_commit()


def monitor_episodes(run: Path, n_timesteps: int, checkpoint_freq: int) -> dict[str, list[Any]] | None:
    """
    The env step at which each training episode of a finished run ended and its return, from the
    run's monitor CSV; None without one.

    A resumed run appends to the CSV and its clock (the ``t`` column) starts again, which splits
    the CSV into one segment per process. Each process but the first resumed from a checkpoint (a
    multiple of ``checkpoint_freq``): the last one from where its episodes end ``n_timesteps`` (less
    the unfinished last episode, shorter than ``checkpoint_freq``), the others from the last
    checkpoint that the one before them reached (0 if none). Episodes that an earlier process logged
    after a later one's start are dropped: the later one trained those steps again.
    """
    path = run / "0.monitor.csv"
    if not path.is_file():
        return None
    table = np.loadtxt(path, delimiter=",", skiprows=2, ndmin=2)
    if table.size == 0:
        return dict(end_step=[], returns=[])
    breaks = np.flatnonzero(np.diff(table[:, 2]) < 0) + 1  # a new process's clock starts again
    segments = np.split(table, breaks)
    ends: list[int] = []
    returns: list[float] = []
    for index, segment in enumerate(segments):
        if index == 0:
            start = 0
        elif index == len(segments) - 1:
            start = int((n_timesteps - segment[:, 1].sum()) // checkpoint_freq * checkpoint_freq)
        else:
            start = int(ends[-1] // checkpoint_freq * checkpoint_freq) if ends else 0
        while ends and ends[-1] > start:
            ends.pop(), returns.pop()
        ends += [int(end) for end in start + np.cumsum(segment[:, 1])]
        returns += [round(float(r), 3) for r in segment[:, 0]]
    return dict(end_step=ends, returns=returns)


#: DSAC's training scalars (SB3 logger keys) that the archive keeps from a run's tensorboard log: the critics'
#: batch-mean return mean and std, where a diverging critic shows first, and the batch's smallest std (logged
#: since c05ea95; the sample the "dsac-t" loss weighs most)
CRITIC_KEYS = ("train/q_mean", "train/return_std", "train/return_std_min")
#: The critic figure's mean axis is linear unless a run's mean passed this return (a runaway critic's tens of
#: thousands next to a sound one's hundreds: then symlog, linear within +-100); a sound critic's 30 to 900 reads
#: on a linear axis, where symlog labelled only 0 and 100
CRITIC_MEAN_LINEAR = 2000.0
#: ... one value per this many env steps, the last logged in each span (the trace's cadence)
CRITIC_EVERY = 1000


def logs_critic(protocol: str, row: str) -> bool:
    """Whether the row's runs log :data:`CRITIC_KEYS` (DSAC's do; SAC's and TQC's have no such keys)."""
    return PROTOCOLS[protocol].rows[row].algo == "dsac"


def critic_scalars(run: Path) -> dict[str, list[list[float]]] | None:
    """
    :data:`CRITIC_KEYS` over a run, ``[[step, value], ...]`` each, from the tensorboard log grid_point writes beside
    the run folder (one event file per process that trained it, merged by :func:`~zoo_scripts.tb_scalars.run_scalars`:
    a resumed process's values replace what the stopped one logged past its checkpoint), the last value logged in
    each :data:`CRITIC_EVERY` span. None when no log holds them or tensorboard is not installed.
    """
    try:
        series = run_scalars(run.parent.parent / "tb", CRITIC_KEYS)
    except ImportError:
        return None
    if not series:
        return None
    result = {}
    for key, values in series.items():
        last = {step // CRITIC_EVERY: (step, value) for step, value in sorted(values.items())}
        result[key] = [[step, float(f"{value:.5g}")] for step, value in last.values()]
    return result


def folder_record(folder: Path, protocol: str, row: str, seed: int, commit: str) -> dict[str, Any]:
    """
    The archive record of a finished run in ``folder``: its ``evaluations.npz`` (steps, returns, lengths), the
    commit, the training episodes, and grid_point's trace (alpha, V and CPU seconds over the run) when it has one,
    with the CPU each of the run's processes trained on where the trace records it (``processes``), and DSAC's
    :func:`critic_scalars` (``critic``) where its tensorboard log holds them. The training episodes are the trace's
    (every env) or else :func:`monitor_episodes`' (env 0's monitor CSV).
    """
    run = run_folder(folder, protocol, row, seed)
    data = np.load(run / "evaluations.npz")
    record = dict(
        protocol=protocol, env=PROTOCOLS[protocol].env, row=row, seed=seed, commit=commit,
        timesteps=data["timesteps"].tolist(), results=data["results"].tolist(), ep_lengths=data["ep_lengths"].tolist(),
    )  # fmt: skip
    if (run / "trace.json").is_file():
        trace = json.loads((run / "trace.json").read_text())
        episodes = trace["train_episodes"]
        record["trace"] = trace["records"]
        if "processes" in trace:  # traces written before grid_point recorded its CPUs have none
            record["processes"] = trace["processes"]
    else:
        episodes = monitor_episodes(run, PROTOCOLS[protocol].n_timesteps, PROTOCOLS[protocol].checkpoint_freq)
    if episodes is not None:
        record["train_episodes"] = episodes
    if logs_critic(protocol, row) and (scalars := critic_scalars(run)) is not None:
        record["critic"] = scalars
    return record


def archive_run(folder: Path, protocol: str, row: str, seed: int, commit: str | None = None) -> Path:
    """Write a finished run's :func:`folder_record` into the archive as JSON, under its :func:`run_commit`."""
    record = folder_record(folder, protocol, row, seed, commit="")  # labelled from the processes it read
    record["commit"] = run_commit(record.get("processes", []), f"{protocol} {row} seed {seed}", commit)
    path = archive_file(protocol, row, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record) + "\n")
    return path


#: What ``collect`` adds to a run archived without it, from its run folder (older archives lack them)
FILLED_KEYS = ("train_episodes", "critic")


def add_missing(folder: Path, protocol: str, row: str, seed: int) -> list[str]:
    """
    Add the :data:`FILLED_KEYS` that an archived run lacks from its run folder, if the folder holds the same run
    (the same evaluations) and has them; the keys added.
    """
    path = archive_file(protocol, row, seed)
    record = json.loads(path.read_text())
    missing = [key for key in FILLED_KEYS if key not in record and (key != "critic" or logs_critic(protocol, row))]
    if not missing or not has_final_model(folder, protocol, row, seed):
        return []
    fresh = folder_record(folder, protocol, row, seed, record["commit"])
    if fresh["timesteps"] != record["timesteps"] or not np.allclose(fresh["results"], record["results"]):
        return []
    added = [key for key in missing if key in fresh]
    if added:
        record.update((key, fresh[key]) for key in added)
        path.write_text(json.dumps(record) + "\n")
    return added


def prune_checkpoint(folder: Path, protocol: str, row: str, seed: int) -> int:
    """
    Remove the checkpoint of a finished run whose record is archived (its final model and evaluations stay), the
    bytes freed: a Humanoid-v4 run's replay buffer makes it 3-6 GB. The run can then no longer be extended to a
    longer budget from where it ended.
    """
    if not (has_final_model(folder, protocol, row, seed) and archive_file(protocol, row, seed).is_file()):
        return 0
    checkpoint = run_folder(folder, protocol, row, seed) / "checkpoint"
    freed = 0
    for path in (checkpoint, *checkpoint_swap(checkpoint)):
        if path.is_dir():
            freed += sum(file.stat().st_size for file in path.rglob("*") if file.is_file())
            shutil.rmtree(path)
    return freed


def config_file(line: Row, env_id: str) -> str | None:
    """The row's own preset file, or ours for an env rl-zoo3's own preset file lacks, else None (the algorithm's own)."""
    if line.conf:
        return str(EXTRA_CONFIGS / line.conf)
    algo = line.algo
    extra = EXTRA_CONFIGS / f"{algo}.yml"
    if algo != "dsac" and extra.is_file() and f"\n{env_id}:" in "\n" + extra.read_text():
        return str(extra)
    return None


def point_command(folder: Path, protocol: str, row: str, seed: int) -> list[str]:
    spec = PROTOCOLS[protocol]
    line = spec.rows[row]
    command = [
        sys.executable, "-m", "zoo_scripts.grid_point", "--env", spec.env, "--variant", row, "--algo", line.algo,
        "--seed", str(seed),
        "-n", str(spec.n_timesteps), "-f", str(folder / protocol), "--eval-freq", str(spec.eval_freq),
        "--eval-episodes", str(spec.eval_episodes), "--checkpoint-freq", str(spec.checkpoint_freq),
        "--hyperparams-json", json.dumps(line.params),
    ]  # fmt: skip
    conf = config_file(line, spec.env)
    return command + (["-conf", conf] if conf else [])


def run_points(folder: Path, todo: list[tuple[str, str, int]], args: argparse.Namespace) -> list[str]:
    """
    Train the unfinished runs of ``todo`` through the runner's queue (``zoo_scripts/runner.py``) and archive each
    one that finishes; the keys of the runs that failed.
    """
    runs = [point_run(folder, *point) for point in todo]
    return run_queue(
        args,
        [run for run in runs if not run.finished],
        dict(runner="learning"),
        resolve=lambda key: point_run(folder, *point_of(key)),
        on_finished=lambda run: print("archived", archive_run(folder, *point_of(run.key)), flush=True),
    )


def points(protocols: list[str], rows: list[str] | None, seeds: list[int] | None) -> list[tuple[str, str, int]]:
    """Every (protocol, row, seed) asked for, seed-major so that a partial grid is balanced."""
    todo = []
    for protocol in protocols:
        spec = PROTOCOLS[protocol]
        for seed in seeds if seeds is not None else spec.seeds:
            todo += [(protocol, row, seed) for row in spec.rows if rows is None or row in rows]
    return todo


def run_record(folder: Path | None, protocol: str, row: str, seed: int) -> dict[str, Any] | None:
    """
    A finished run's record (:func:`folder_record` from ``folder``, else the archive's); None if unfinished.
    ``folder`` None: the archive's only (the results pages, which a rerun must reproduce anywhere).
    """
    if folder is not None and has_final_model(folder, protocol, row, seed):
        run = run_folder(folder, protocol, row, seed)
        return _cached_record(folder, protocol, row, seed, (run / "evaluations.npz").stat().st_mtime_ns)
    path = archive_file(protocol, row, seed)
    if path.is_file():
        return _cached_archive(path, path.stat().st_mtime_ns)
    return None


@functools.lru_cache(maxsize=4096)
def _cached_record(folder: Path, protocol: str, row: str, seed: int, _mtime: int) -> dict[str, Any]:
    return folder_record(folder, protocol, row, seed, commit="")


@functools.lru_cache(maxsize=4096)
def _cached_archive(path: Path, _mtime: int) -> dict[str, Any]:
    return json.loads(path.read_text())


def evaluations(folder: Path, protocol: str, row: str, seed: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Evaluation steps and mean returns of a finished run (from ``folder``, else the archive); None if unfinished."""
    record = run_record(folder, protocol, row, seed)
    if record is None:
        return None
    return np.array(record["timesteps"]), np.array(record["results"]).mean(axis=1)


def record_part(folder: Path | None, protocol: str, row: str, seed: int, key: str) -> Any | None:
    """
    One part of a finished run's record (from ``folder``, else the archive): ``trace`` (grid_point's records of
    alpha, V and CPU seconds), ``processes`` (the env step each process began at, its CPU), ``train_episodes`` or
    ``critic`` (:func:`critic_scalars`); None if the run is unfinished or its record lacks the part.
    """
    record = run_record(folder, protocol, row, seed)
    return None if record is None else record.get(key)


def cpu_line(folder: Path, protocol: str) -> str:
    """
    The CPUs the protocol's finished runs trained on, with how many runs each (a run resumed on another CPU
    counts under both), from the runs that recorded them; "" if none did.
    """
    runs: collections.Counter[str] = collections.Counter()
    for source, row, _ in table_rows(protocol):
        for seed in PROTOCOLS[source].seeds:
            processes = record_part(folder, source, row, seed, "processes") or []
            runs.update({f"{p['cpu']}, {p['capability']}, torch {p['torch']}" for p in processes})
    if not runs:
        return ""
    return (
        "The runs' CPUs (as grid_point recorded each process): "
        + "; ".join(f"{cpu}: {count} run{'s' * (count != 1)}" for cpu, count in sorted(runs.items()))
        + "."
    )


def at_budget(steps: np.ndarray, budget: int, eval_freq: int) -> int | None:
    """
    The index of the evaluation at ``budget`` env steps, None if there is none. With ``n_envs`` envs rl-zoo3
    evaluates every ``eval_freq // n_envs`` rollout steps, so the k-th evaluation lands ``k * (eval_freq % n_envs)``
    steps before ``k * eval_freq``, never after it: the last evaluation at or before ``budget`` counts if it is
    less than half an ``eval_freq`` before it.
    """
    steps = np.asarray(steps)
    before = np.flatnonzero(steps <= budget)
    if not len(before):
        return None
    index = int(before[-1])
    return index if budget - int(steps[index]) < eval_freq / 2 else None


def scores_at(folder: Path, protocol: str, row: str, budget: int) -> np.ndarray:
    """
    Each finished seed's evaluation return at ``budget`` env steps (:func:`at_budget`). A finished run without an
    evaluation there is an error (as in :func:`final_scores`), not a column with one seed fewer.
    """
    values = []
    for seed in PROTOCOLS[protocol].seeds:
        run = evaluations(folder, protocol, row, seed)
        if run is None:
            continue  # running or not started: only whole runs count
        steps, returns = run
        index = at_budget(steps, budget, PROTOCOLS[protocol].eval_freq)
        if index is None:
            raise ValueError(
                f"{protocol} {row} seed {seed}: no evaluation at {budget:,} steps (its evaluations run from "
                f"{int(steps[0]):,} to {int(steps[-1]):,})"
            )
        values.append(float(returns[index]))
    return np.array(values)


def final_scores(folder: Path, protocol: str, row: str) -> np.ndarray:
    """
    Each finished seed's mean evaluation return over the ``final_window`` evaluations at the window's budgets
    (:func:`at_budget` of ``final_window_start``, ..., ``n_timesteps``). A finished run without one of them
    (evaluations that stop short of the budget, or with a gap) is an error, not a score over other budgets.
    """
    spec = PROTOCOLS[protocol]
    budgets = range(spec.final_window_start, spec.n_timesteps + 1, spec.eval_freq)
    values = []
    for seed in spec.seeds:
        run = evaluations(folder, protocol, row, seed)
        if run is None:
            continue
        steps, returns = run
        indices = [at_budget(steps, budget, spec.eval_freq) for budget in budgets]
        if None in indices:
            missing = [f"{budget:,}" for budget, index in zip(budgets, indices, strict=True) if index is None]
            raise ValueError(
                f"{protocol} {row} seed {seed}: no evaluation at {', '.join(missing)} steps (its last is at "
                f"{int(steps[-1]):,}): the final window needs one at each of {', '.join(f'{b:,}' for b in budgets)}"
            )
        values.append(float(returns[indices].mean()))
    return np.array(values)


def training_scores(folder: Path, protocol: str, row: str) -> tuple[np.ndarray, np.ndarray]:
    """
    Each finished seed's mean return over the training episodes that ended within the final
    ``(final_window - 1) * eval_freq`` env steps (the span of the last ``final_window`` evaluations),
    and how many episodes that is; seeds whose training episodes were not kept, or none of which ended in the
    window (an episode longer than it), are left out.
    """
    spec = PROTOCOLS[protocol]
    first = spec.final_window_start
    means, counts = [], []
    for seed in spec.seeds:
        episodes = record_part(folder, protocol, row, seed, "train_episodes")
        if episodes:
            ends, returns = np.array(episodes["end_step"]), np.array(episodes["returns"])
            in_window = returns[(ends > first) & (ends <= spec.n_timesteps)]
            if not len(in_window):
                continue
            means.append(float(in_window.mean()))
            counts.append(len(in_window))
    return np.array(means), np.array(counts)


def iqm_with_ci(scores: np.ndarray, reps: int = 5000, seed: int = 0) -> tuple[float, float, float]:
    """
    rliable's IQM (``metrics.aggregate_iqm``) and its 95 % percentile-bootstrap confidence interval over the runs
    of one task: rliable's stratified bootstrap on one task, the runs drawn with replacement ``reps`` times.

    The draws come from a generator seeded with ``seed`` (numpy's PCG64), so that a report reads the same on every
    call: rliable's own ``StratifiedBootstrap`` draws from numpy's global generator whatever its ``random_state``.
    Each resample is drawn on its own (one ``choice`` call each, as the archived pages were made) and their IQMs
    are taken in one ``trim_mean`` over the resamples, as ``aggregate_iqm`` takes it over one (the same values,
    13x faster).
    """
    from rliable import metrics
    from scipy import stats

    if not np.all(np.isfinite(scores)):
        raise ValueError(f"scores must be finite returns (a NaN or inf comes from a broken record): got {scores}")
    generator = np.random.default_rng(seed)
    runs = scores.reshape(-1, 1)  # (runs, tasks): one task
    resamples = np.stack([generator.choice(len(runs), runs.shape)[:, 0] for _ in range(reps)])
    draws = stats.trim_mean(runs[resamples, 0], proportiontocut=0.25, axis=1)
    tail = (1.0 - 0.95) / 2
    low, high = np.percentile(draws, [100 * tail, 100 * (1.0 - tail)])
    return float(metrics.aggregate_iqm(runs)), float(low), float(high)


#: The most seeds whose 95 % bootstrap interval of the IQM is always their range (:func:`small_sample_note`)
RANGE_SEEDS = 4


def small_sample_note(counts: list[int]) -> str:
    """
    A table's footnote when one of its cells has ``RANGE_SEEDS`` seeds or fewer, else "". There the 95 % interval
    of :func:`iqm_with_ci` is the range of the seeds: a draw whose IQM is the worst seed's score (three of four
    draws on it, or all of three) comes more often than 2.5 % (13 / 256 at 4 seeds, 1 / 27 at 3); and with 3 or
    fewer the IQM is the mean (rliable trims a quarter of the runs, rounded down, from each end).
    """
    fewest = min((count for count in counts if count), default=None)
    if fewest is None or fewest > RANGE_SEEDS:
        return ""
    return (
        f"With {RANGE_SEEDS} seeds or fewer (here {fewest} in the smallest cell) an interval is the range of the"
        " seeds' scores, and with 3 or fewer the IQM is their mean: two such rows' intervals are apart only when"
        " every seed of one scores above every seed of the other."
    )


def ci_cell(interval: tuple[float, float, float] | None) -> str:
    """A report's cell of an :func:`iqm_with_ci` result: ``IQM [low, high]``, ``-`` for None."""
    return "{:.0f} [{:.0f}, {:.0f}]".format(*interval) if interval else "-"


def iqm_cell(scores: np.ndarray) -> str:
    """A report's cell: ``IQM [low, high]`` of :func:`iqm_with_ci`, ``-`` without scores."""
    return ci_cell(iqm_with_ci(scores) if len(scores) else None)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's P(a run of ``x`` beats a run of ``y``) over the runs of one task (Mann-Whitney U; ties count half)."""
    from rliable import metrics

    return float(metrics.probability_of_improvement(x.reshape(-1, 1), y.reshape(-1, 1)))


def report(folder: Path, protocol: str, output: Path) -> str:
    """Markdown tables (IQM [95 % CI], median, min, seeds) and the sample-efficiency figure of one protocol."""
    spec = PROTOCOLS[protocol]
    lines = [f"### {protocol}: {spec.env}, {spec.n_timesteps:,} steps, seeds {list(spec.seeds)}", ""]
    finished = [run_record(folder, s, row, seed) for s, row, _ in table_rows(protocol) for seed in PROTOCOLS[s].seeds]
    if not any(finished):
        rows = ", ".join(row for _, row, _ in table_rows(protocol))
        return "\n".join([*lines, f"No run finished yet (rows: {rows}; `list` says where each stands).", ""]) + "\n"
    lines += status_lines(folder, protocol)
    window, first_of_window = spec.final_window, spec.final_window_start
    columns = [f"{b:,} steps" for b in spec.budgets]
    columns += [f"mean of {first_of_window:,}-{spec.n_timesteps:,}"] if window > 1 else []
    header = "| row | what it changes | " + " | ".join(columns) + " | seeds done | commit |"
    lines += [header, "|" + "---|" * (len(columns) + 4)]
    counts: list[int] = []
    for source, row, line in table_rows(protocol):
        cells, done = [], 0
        per_column = [scores_at(folder, source, row, budget) for budget in spec.budgets]
        per_column += [final_scores(folder, source, row)] if window > 1 else []
        for scores in per_column:
            done = max(done, len(scores))
            counts.append(len(scores))
            cells.append(iqm_cell(scores))
        if done:
            commits = commits_cell(folder, source, row)
            lines.append(
                f"| {row_label(protocol, source, row)} | {line.note} | " + " | ".join(cells) + f" | {done} | {commits} |"
            )
    lines += [
        "",
        "Each cell: IQM of the seeds' deterministic evaluation return [95 % stratified-bootstrap CI] (rliable)."
        " The commit is the one the row's runs ran on (`git worktree add --detach <dir> <commit>` reruns them there).",
    ]
    if window > 1:  # the training table's cells too, which may have fewer seeds (the pooled table's have more)
        counts += [len(training_scores(folder, source, row)[0]) for source, row, _ in table_rows(protocol)]
    if note := small_sample_note(counts):
        lines.append(note)
    if window > 1:
        lines.append(
            f"The last column scores each seed by its mean over the last {window} evaluations ({first_of_window:,} to "
            f"{spec.n_timesteps:,} steps), which one evaluation's swings move less."
        )
    lines.append("")
    lines += [median_table(folder, protocol), ""]
    if window > 1:
        lines += [training_table(folder, protocol), ""]
    if spec.pooled_with:
        lines += [pooled_table(folder, protocol), ""]
    lines += [table, ""] if (table := cost_table(folder, protocol)) else []
    plot_curves(folder, protocol, output / f"learning_{protocol}.png")
    lines.append(f"![{protocol}](learning_{protocol}.png)")
    if table := trace_table(folder, protocol):
        lines += ["", table]
    if plot_traces(folder, protocol, output / f"learning_{protocol}_alpha.png"):
        lines += ["", f"![{protocol}: alpha and V](learning_{protocol}_alpha.png)"]
    if plot_critics(folder, protocol, output / f"learning_{protocol}_critic.png"):
        lines += ["", f"![{protocol}: the critics' return mean and std](learning_{protocol}_critic.png)"]
    return "\n".join(lines) + "\n"


def commits_cell(folder: Path | None, protocol: str, row: str) -> str:
    """
    The commits a row's finished runs ran on: ``d31bace``, or ``c519c3d (seed 0), 9fa6652 (seeds 1-6)`` where
    they differ; a run finished in ``folder`` but not archived yet ran on "this checkout".
    """
    seeds: dict[str, list[int]] = {}
    for seed in PROTOCOLS[protocol].seeds:
        if (record := run_record(folder, protocol, row, seed)) is not None:
            seeds.setdefault(record["commit"] or "this checkout", []).append(seed)
    if len(seeds) == 1:
        return next(iter(seeds))
    return ", ".join(f"{commit} (seed{'s' if len(found) > 1 else ''} {seed_ranges(found)})" for commit, found in seeds.items())


def seed_ranges(seeds: list[int]) -> str:
    """``[0, 1, 2, 4, 6, 7]`` -> ``0-2, 4, 6-7``."""
    runs: list[list[int]] = []
    for seed in sorted(seeds):
        if runs and seed == runs[-1][-1] + 1:
            runs[-1].append(seed)
        else:
            runs.append([seed])
    return ", ".join(f"{run[0]}-{run[-1]}" if len(run) > 1 else f"{run[0]}" for run in runs)


def table_rows(protocol: str) -> list[tuple[str, str, Row]]:
    """``(protocol of the runs, row, Row)`` of a report: the protocol's own rows, then the compared ones."""
    spec = PROTOCOLS[protocol]
    own = [(protocol, row, line) for row, line in spec.rows.items()]
    return own + [(source, row, PROTOCOLS[source].rows[row]) for source, row in spec.compare_with]


def row_label(protocol: str, source: str, row: str) -> str:
    """A row's name in ``protocol``'s report: a compared row names the protocol it comes from."""
    return row if source == protocol else f"{row} ({source})"


def training_table(folder: Path, protocol: str) -> str:
    """IQM [95 % CI] of :func:`training_scores`: the training episodes over the span of the final window."""
    spec = PROTOCOLS[protocol]
    first = spec.final_window_start
    lines = [
        f"| row | training episodes ending in ({first:,}, {spec.n_timesteps:,}]: IQM of the seeds' mean return"
        " | episodes per seed | seeds |",
        "|---|---|---|---|",
    ]
    for source, row, _ in table_rows(protocol):
        scores, counts = training_scores(folder, source, row)
        if len(scores):
            cells = [row_label(protocol, source, row), iqm_cell(scores), f"{counts.min()}-{counts.max()}"]
            lines.append("| " + " | ".join(cells) + f" | {len(scores)} |")
    lines.append("")
    lines.append(
        "Training episodes act with the stochastic policy's exploration noise; the seeds are those whose training"
        " episodes were kept (archived with the run, or in its folder)."
    )
    return "\n".join(lines)


def pooled_table(folder: Path, protocol: str) -> str:
    """
    IQM [95 % CI] of each row with its seeds pooled over ``protocol`` and its ``pooled_with`` protocols: at the final
    budget, over the final window and in its training episodes; and how often a DSAC seed beats one of the row's at
    the final budget (:func:`probability_of_improvement`).
    """
    spec = PROTOCOLS[protocol]
    sources = sorted((protocol, *spec.pooled_with), key=lambda source: min(PROTOCOLS[source].seeds))
    end, first = spec.n_timesteps, spec.final_window_start
    measures: dict[str, Callable[[str, str], np.ndarray]] = {
        f"{end:,} steps": lambda source, row: scores_at(folder, source, row, end),
        f"mean of {first:,}-{end:,}": lambda source, row: final_scores(folder, source, row),
        f"training episodes ending in ({first:,}, {end:,}]": lambda source, row: training_scores(folder, source, row)[0],
    }
    pooled = {
        row: [np.concatenate([measure(source, row) for source in sources]) for measure in measures.values()]
        for row in spec.rows
    }
    lines = [
        f"Pooled over {' and '.join(f'`{source}`' for source in sources)} (same rows and settings, seeds "
        f"{sorted(seed for source in sources for seed in PROTOCOLS[source].seeds)}):",
        "",
        "| row | " + " | ".join(measures) + f" | P(a dsac seed beats one of the row's) at {end:,} | seeds |",
        "|" + "---|" * (len(measures) + 3),
    ]
    dsac = pooled["dsac"][0]
    for row, scores in pooled.items():
        if not len(scores[0]):
            continue
        beats = "-" if row == "dsac" or not len(dsac) else f"{probability_of_improvement(dsac, scores[0]):.2f}"
        lines.append(f"| {row} | " + " | ".join(map(iqm_cell, scores)) + f" | {beats} | {len(scores[0])} |")
    return "\n".join(lines)


def median_table(folder: Path, protocol: str) -> str:
    """Median and worst seed at every budget; on Pendulum also the seeds below -400 (unsolved)."""
    spec = PROTOCOLS[protocol]
    pendulum = spec.env == "Pendulum-v1"
    header = "| row | " + " | ".join(f"median / worst seed at {b:,}" for b in spec.budgets) + " |"
    header += " seeds below -400 at 6,000 / at the end |" if pendulum else ""
    lines = [header, "|" + "---|" * (len(spec.budgets) + 1 + int(pendulum))]
    for source, row, _ in table_rows(protocol):
        per_budget = [scores_at(folder, source, row, budget) for budget in spec.budgets]
        if not len(per_budget[-1]):
            continue
        name = row_label(protocol, source, row)
        cells = [f"{np.median(x):.1f} / {x.min():.1f}" if len(x) else "-" for x in per_budget]
        line = f"| {name} | " + " | ".join(cells) + " |"
        if pendulum:
            at_6000, last = scores_at(folder, source, row, 6000), per_budget[-1]
            line += f" {int((at_6000 < -400).sum())} of {len(at_6000)} / {int((last < -400).sum())} of {len(last)} |"
        lines.append(line)
    return "\n".join(lines)


def pyplot() -> ModuleType:
    """matplotlib's pyplot on the file-only Agg backend (imported here: running and collecting do not need it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path) -> None:
    """Write a report figure (90 dpi PNG) and free it."""
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    pyplot().close(fig)


def seed_lines(
    folder: Path | None, protocol: str, key: str, colours: Sequence[Any]
) -> list[tuple[str, str, Any, Any, str | None]]:
    """
    For a figure of one line per seed: (source protocol, row, the run's :func:`record_part` ``key``, the row's
    colour, the row's label on its first line else None) of every finished run of the protocol's table rows that
    keeps the part, rows in table order.
    """
    runs = [
        (source, row, part)
        for source, row, _ in table_rows(protocol)
        for seed in PROTOCOLS[source].seeds
        if (part := record_part(folder, source, row, seed, key))
    ]
    colour = dict(zip(dict.fromkeys(row for _, row, _ in runs), colours, strict=False))
    lines, labelled = [], set()
    for source, row, part in runs:
        lines.append((source, row, part, colour[row], None if row in labelled else row_label(protocol, source, row)))
        labelled.add(row)
    return lines


def plot_curves(folder: Path, protocol: str, path: Path) -> None:
    """
    IQM of the evaluation return over seeds at every evaluation, with its 95 % CI band; a row of one finished seed
    so far is drawn as that seed's curve (its band is the curve itself).
    """
    plt = pyplot()
    spec = PROTOCOLS[protocol]
    budgets = list(range(spec.eval_freq, spec.n_timesteps + 1, spec.eval_freq))
    fig, ax = plt.subplots(figsize=(10, 4.8))
    colours = plt.get_cmap("tab20").colors
    for index, (source, row, line) in enumerate(table_rows(protocol)):
        xs, iqms, lows, highs = [], [], [], []
        for budget in budgets:
            scores = scores_at(folder, source, row, budget)
            if len(scores):
                iqm, low, high = iqm_with_ci(scores, reps=1000)
                xs.append(budget), iqms.append(iqm), lows.append(low), highs.append(high)
        if xs:
            n = len(scores_at(folder, source, row, xs[-1]))
            style = "--" if line.algo != "dsac" else "-"
            colour = colours[(2 * index) % 20 + (2 * index) // 20]
            ax.plot(xs, iqms, style, color=colour, label=f"{row_label(protocol, source, row)}, {n} seed{'s' * (n != 1)}")
            ax.fill_between(xs, lows, highs, alpha=0.12, color=colour)
    ax.set_xlabel("env steps")
    ax.set_ylabel("evaluation return (IQM over seeds)")
    ax.set_title(f"{spec.env}: IQM and 95 % bootstrap CI")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    save_figure(fig, path)


def cpu_at(records: list[dict[str, Any]], step: float) -> float:
    """The CPU seconds a run had taken at ``step`` env steps, interpolated between its trace's records."""
    steps = [0, *(r["step"] for r in records)]
    seconds = [0.0, *(r["cpu_seconds"] for r in records)]
    return float(np.interp(step, steps, seconds))


def cost_table(folder: Path, protocol: str) -> str:
    """
    What each row's runs cost, from their traces: CPU hours per run, env steps per CPU second, and (with the
    protocol's ``cost_target``) the CPU hours until a seed's evaluation first reached that return.
    """
    spec = PROTOCOLS[protocol]
    target = spec.cost_target
    columns = ["CPU hours per run: median [min, max]", "env steps per CPU second"]
    columns += (
        [f"CPU hours to a first evaluation >= {target:g}: median (seeds that got there)", "env steps to it: median"]
        if target
        else []
    )
    lines = ["| row | " + " | ".join(columns) + " | seeds with a trace |", "|" + "---|" * (len(columns) + 2)]
    for source, row, _ in table_rows(protocol):
        hours, rates, steps_to, hours_to, traced = [], [], [], [], 0
        for seed in PROTOCOLS[source].seeds:
            records, run = record_part(folder, source, row, seed, "trace"), evaluations(folder, source, row, seed)
            if not records or run is None:
                continue
            traced += 1
            total = records[-1]["cpu_seconds"]
            hours.append(total / 3600)
            rates.append(records[-1]["step"] / total)
            if target is not None:
                steps, returns = run
                first = np.flatnonzero(returns >= target)
                # A seed that never got there counts as never (inf): the median is over every seed
                steps_to.append(float(steps[first[0]]) if len(first) else np.inf)
                hours_to.append(cpu_at(records, steps_to[-1]) / 3600 if len(first) else np.inf)
        if not traced:
            continue
        cells = [f"{np.median(hours):.2f} [{min(hours):.2f}, {max(hours):.2f}]", f"{np.median(rates):.1f}"]
        if target is not None:
            got, cpu, step = int(np.isfinite(steps_to).sum()), np.median(hours_to), np.median(steps_to)
            cells.append(f"{cpu:.2f} ({got} of {traced})" if np.isfinite(cpu) else f"- ({got} of {traced})")
            cells.append(f"{step:,.0f}" if np.isfinite(step) else "-")
        lines.append(f"| {row_label(protocol, source, row)} | " + " | ".join(cells) + f" | {traced} |")
    if len(lines) == 2:
        return ""
    lines += [
        "",
        "CPU seconds are the run process's own (`time.process_time`, one thread), evaluations included; a resumed "
        "run's go on from its checkpoint's, so they are what the run would have taken without the stop (the start-up "
        "of each process, and what a stopped process trained after its last checkpoint, are left out). The medians to "
        "the return count a seed that never reached it as never (`-` when half of them or more never did); env steps "
        "to it do not depend on the machine.",
    ]
    if cpus := cpu_line(folder, protocol):
        lines += ["", cpus]
    return "\n".join(lines)


#: The longest budget the controllers had run on Humanoid-v4 and Swimmer-v4 before the paper protocols: the trace
#: table asks whether the controller still adapts after it
ADAPT_CHECK_FROM = 60_000


def controller_defaults() -> dict[str, Any]:
    """The alpha controllers' default arguments (the Table 2 preset leaves the clamps and the band at these)."""
    import inspect

    from sb3_dsac.callbacks import AlphaController

    return {name: p.default for name, p in inspect.signature(AlphaController.__init__).parameters.items()}


def row_controller(protocol: str, row: str) -> dict[str, Any]:
    """
    The clamps and band of a row's controller: its ``alpha_controller`` arguments (a row that sets one, as
    ``dsac-tuned`` or ``exp-adaptive-alpha-min-0.01``) over the defaults, which the Table 2 preset's YAML
    controller keeps.
    """
    overrides = PROTOCOLS[protocol].rows[row].params.get("alpha_controller")
    arguments = {**controller_defaults(), **(overrides if isinstance(overrides, dict) else {})}
    return {name: float(arguments[name]) for name in ("alpha_min", "alpha_max", "v_low", "v_high")}


def trace_table(folder: Path, protocol: str) -> str:
    """
    Per seed of the rows driven by an alpha controller: alpha at the budgets, the epochs whose ``V`` was in the
    band, the epochs after :data:`ADAPT_CHECK_FROM` steps with alpha at a clamp, and the last step alpha moved.
    """
    spec = PROTOCOLS[protocol]
    clamps: dict[tuple[float, float], None] = {}  # the rows' (alpha_min, alpha_max), in order
    gaps: list[np.ndarray] = []
    lines = [
        "| row | seed | alpha at " + " / ".join(f"{b:,}" for b in spec.budgets) + " | epochs | V in the band: all epochs"
        f" / after {ADAPT_CHECK_FROM:,} | epochs after {ADAPT_CHECK_FROM:,} with alpha at a clamp | alpha last moved at |",
        "|---|---|---|---|---|---|---|",
    ]
    for source, row, _ in table_rows(protocol):
        for seed in PROTOCOLS[source].seeds:
            records = [r for r in record_part(folder, source, row, seed, "trace") or [] if "V" in r]
            if not records:
                continue
            steps = np.array([r["step"] for r in records])
            alphas = np.array([r["alpha"] for r in records])
            in_band = np.array([r["in_band"] for r in records])
            late = steps > ADAPT_CHECK_FROM
            bounds = row_controller(source, row)
            alpha_min, alpha_max = bounds["alpha_min"], bounds["alpha_max"]
            clamps[alpha_min, alpha_max] = None
            gaps.append(np.diff(steps))
            clamped = (alphas <= alpha_min * (1 + 1e-6)) | (alphas >= alpha_max * (1 - 1e-6))
            moved = np.flatnonzero(np.abs(np.diff(np.log(alphas))) > 1e-6)
            at = [f"{alphas[min(np.searchsorted(steps, b), len(steps) - 1)]:.3g}" for b in spec.budgets]
            cells = [
                row_label(protocol, source, row), str(seed), " / ".join(at), str(int(records[-1]["epoch"])),
                f"{in_band.mean():.0%} / {in_band[late].mean():.0%}" if late.any() else f"{in_band.mean():.0%} / -",
                f"{clamped[late].mean():.0%}" if late.any() else "-",
                f"{int(steps[moved[-1] + 1]):,}" if len(moved) else "never",
            ]  # fmt: skip
            lines.append("| " + " | ".join(cells) + " |")
    if len(lines) == 2:
        return ""
    spacing = int(float(f"{np.median(np.concatenate(gaps)):.2g}")) if sum(len(g) for g in gaps) else 0
    if len(clamps) == 1:
        ((low, high),) = clamps
        clamp_text = f"alpha_min = {low:g} or alpha_max = {high:g}"
    else:
        clamp_text = "the row's alpha_min or alpha_max (" + ", ".join(f"{low:g} / {high:g}" for low, high in clamps) + ")"
    lines += [
        "",
        f"One record per {spacing:,} env steps or so (the median spacing of grid_point's trace, about one per"
        f" controller epoch); a clamp is {clamp_text}.",
    ]
    return "\n".join(lines)


def plot_traces(folder: Path, protocol: str, path: Path) -> bool:
    """alpha over env steps for every traced run, and V with the band for the controller's rows; False if none."""
    plt = pyplot()
    runs = seed_lines(folder, protocol, "trace", plt.get_cmap("tab10").colors)
    if not runs:
        return False
    with_v = any("V" in r for _, _, records, _, _ in runs for r in records)
    fig, axes = plt.subplots(2 if with_v else 1, 1, figsize=(10, 7 if with_v else 4), sharex=True, squeeze=False)
    bands: dict[tuple[float, float], list[str]] = {}  # the band of each row that logs V: the rows' labels
    for source, row, records, colour, label in runs:
        steps = [r["step"] for r in records]
        axes[0, 0].plot(steps, [r["alpha"] for r in records], color=colour, lw=1, alpha=0.8, label=label)
        v_records = [r for r in records if "V" in r]
        if with_v and v_records:
            v_steps, v = [r["step"] for r in v_records], [r["V"] for r in v_records]
            axes[1, 0].plot(v_steps, v, color=colour, lw=1, alpha=0.8, label=label)
            if label is not None:  # once per row
                bounds = row_controller(source, row)
                bands.setdefault((bounds["v_low"], bounds["v_high"]), []).append(label)
    axes[0, 0].set_yscale("log")
    axes[0, 0].set_ylabel("alpha")
    axes[0, 0].legend(fontsize=8, frameon=False)
    axes[0, 0].set_title(f"{PROTOCOLS[protocol].env}: alpha (and V) of every seed over the run")
    if with_v:
        axes[1, 0].set_yscale("log")
        for (v_low, v_high), labels in bands.items():
            name = f"band [{v_low:.3g}, {v_high:.3g}]" + (f" ({', '.join(labels)})" if len(bands) > 1 else "")
            axes[1, 0].axhspan(v_low, v_high, color="grey", alpha=0.15, label=name)
        axes[1, 0].set_ylabel("V (critic-loss variance, relative)")
        axes[1, 0].legend(fontsize=8, frameon=False)
    axes[-1, 0].set_xlabel("env steps")
    save_figure(fig, path)
    return True


def plot_critics(folder: Path | None, protocol: str, path: Path) -> bool:
    """
    DSAC's critics over env steps for every run that kept them (:func:`critic_scalars`): the batch-mean return mean
    (``train/q_mean``; linear axis, symlog past :data:`CRITIC_MEAN_LINEAR` where a run's went further) and std
    (``train/return_std``, log axis) the critics predict, one line per seed, and dotted the batch's smallest std where
    the run logged it; False if none.
    """
    plt = pyplot()
    runs = seed_lines(folder, protocol, "critic", plt.get_cmap("tab10").colors)
    if not runs:
        return False
    fig, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    with_min = False
    for _, _, scalars, colour, label in runs:
        for ax, key in zip(axes, ("train/q_mean", "train/return_std"), strict=True):
            steps, values = zip(*scalars[key], strict=True) if scalars.get(key) else ((), ())
            ax.plot(steps, values, color=colour, lw=1, alpha=0.8, label=label)
        if scalars.get("train/return_std_min"):
            with_min = True
            steps, values = zip(*scalars["train/return_std_min"], strict=True)
            axes[1].plot(steps, values, ":", color=colour, lw=1, alpha=0.8)
    peak = max((abs(value) for _, _, scalars, _, _ in runs for _, value in scalars.get("train/q_mean") or ()), default=0.0)
    if peak > CRITIC_MEAN_LINEAR:  # a runaway critic's thousands next to a sound one's tens
        axes[0].set_yscale("symlog", linthresh=100.0)
    axes[0].set_ylabel("critics' mean return (train/q_mean)")
    axes[0].axhline(0.0, color="grey", lw=0.5)
    axes[0].legend(fontsize=8, frameon=False)
    axes[0].set_title(f"{PROTOCOLS[protocol].env}: DSAC's critics, batch means over each logging span, every seed")
    axes[1].set_yscale("log")
    axes[1].set_ylabel("critics' return std (train/return_std)")
    if with_min:
        axes[1].set_title("dotted: the smallest std in the batch (train/return_std_min)", fontsize=9)
    axes[1].set_xlabel("env steps")
    save_figure(fig, path)
    return True


def status_lines(folder: Path, protocol: str) -> list[str]:
    """
    One line per run of the rows ``protocol``'s tables show (its own and those of other protocols) that is not
    finished (``list`` says how far each has got).
    """
    runs = [(source, row, seed) for source, row, _ in table_rows(protocol) for seed in PROTOCOLS[source].seeds]
    left = [
        f"- {row_label(protocol, source, row)} seed {seed}"
        for source, row, seed in sorted(runs, key=lambda run: run[2])
        if run_record(folder, source, row, seed) is None
    ]
    if not left:
        return []
    total = len(runs)
    return [f"**In progress**: {total - len(left)} of {total} runs of these tables finished. Not finished yet:", "", *left, ""]


@dataclass(frozen=True)
class Claim:
    """A results page's claim: row ``a`` of ``protocol`` against row ``b`` over the protocol's final window."""

    text: str
    protocol: str
    a: str
    b: str
    #: What the source reads, for scale (the paper's figure, rl-zoo3's published score), or ""
    anchor: str = ""
    #: ``b``'s protocol, when the compared row comes from another protocol (same env and budget)
    b_protocol: str = ""

    @property
    def b_source(self) -> str:
        """The protocol whose runs row ``b`` reads: ``b_protocol``, else the claim's own."""
        return self.b_protocol or self.protocol


def claim_scores(folder: Path | None, claim: Claim) -> tuple[np.ndarray, np.ndarray]:
    """The :func:`final_scores` of the claim's rows ``a`` and ``b``."""
    return final_scores(folder, claim.protocol, claim.a), final_scores(folder, claim.b_source, claim.b)


def verdict(
    folder: Path | None, claim: Claim, scores: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[str, str, str, str]:
    """
    ``a``'s and ``b``'s IQM [95 % CI] cells, P(a seed of ``a`` beats one of ``b``) and the verdict: reproduced
    (``a``'s interval above ``b``'s), not reproduced at this budget (below), inconclusive (the intervals overlap), or
    in progress (seeds missing). Each seed scores its mean over the protocol's final window (:func:`claim_scores`,
    unless ``scores`` gives them).
    """
    spec, b_spec = PROTOCOLS[claim.protocol], PROTOCOLS[claim.b_source]
    a, b = claim_scores(folder, claim) if scores is None else scores
    a_ci, b_ci = (iqm_with_ci(x) if len(x) else None for x in (a, b))
    cells = ci_cell(a_ci), ci_cell(b_ci)
    beats = f"{probability_of_improvement(a, b):.2f}" if len(a) and len(b) else "-"
    if a_ci is None or b_ci is None or len(a) < len(spec.seeds) or len(b) < len(b_spec.seeds):
        done = f"a: {len(a)} of {len(spec.seeds)} seeds finished, b: {len(b)} of {len(b_spec.seeds)}"
        return (*cells, beats, f"in progress ({done})")
    if a_ci[1] > b_ci[2]:
        return (*cells, beats, "reproduced")
    if a_ci[2] < b_ci[1]:
        return (*cells, beats, "not reproduced at this budget")
    return (*cells, beats, "inconclusive (intervals overlap)")


def claims_table(folder: Path, claims: tuple[Claim, ...]) -> str:
    """One line per claim: where it is measured, a against b, their IQM [95 % CI], P(a beats b), the verdict."""
    lines = [
        "| claim | a against b | a | b | P(a seed of a beats one of b) | verdict | for scale |",
        "|---|---|---|---|---|---|---|",
    ]
    counts: list[int] = []
    for claim in claims:
        spec = PROTOCOLS[claim.protocol]
        where = f"{claim.text} (`{claim.protocol}`: {spec.env}, {spec.n_timesteps:,} steps)"
        b = row_label(claim.protocol, claim.b_source, claim.b)
        scores = claim_scores(folder, claim)
        cells = [where, f"{claim.a} against {b}", *verdict(folder, claim, scores), claim.anchor or "-"]
        lines.append("| " + " | ".join(cells) + " |")
        counts += [len(seeds) for seeds in scores]
    lines += [
        "",
        "a and b: IQM [95 % CI] of the seeds' mean deterministic evaluation return over the protocol's last"
        " evaluations (the final-window column of its table; the final budget's column where the window is one"
        " evaluation). A claim is reproduced when a's 95 % stratified-bootstrap interval lies above b's, not"
        " reproduced when it lies below, inconclusive when they overlap (the ends compared before rounding). A claim"
        " that a learns at least as well as b is read the same way: an overlap is no evidence either way, and only"
        " intervals apart decide it.",
    ]
    if note := small_sample_note(counts):
        lines[-1] += " " + note
    return "\n".join(lines)


@dataclass(frozen=True)
class Page:
    """A results page of ``docs/results/``: its text, its claims and its protocols, all written by ``report --page``."""

    title: str
    #: What the page measures and how to read it (no numbers: those are generated)
    preamble: str
    protocols: tuple[str, ...]
    claims: tuple[Claim, ...] = ()
    #: Rerun steps before the runs (a command and what it does), e.g. a study whose result a protocol's row reads
    first_steps: tuple[str, ...] = ()


def mujoco_claims(protocol: str) -> tuple[Claim, ...]:
    """DSAC against SAC and against TQC on one protocol of the learning benchmark."""
    return tuple(Claim(f"DSAC learns at least as well as {b.upper()}", protocol, "dsac", b) for b in ("sac", "tqc"))


PAGES: dict[str, Page] = {
    "learning": Page(
        title="Learning benchmark: DSAC next to SB3 SAC and sb3-contrib TQC at equal env steps",
        preamble=(
            "Each algorithm runs with its rl-zoo3 preset (DSAC's from `hyperparams/dsac.yml`, SAC's and TQC's from"
            " rl-zoo3's own files or `benchmarks/hyperparams/`), deterministic evaluation on a separate env, scored"
            " with rliable: interquartile mean (IQM) over seeds and its 95 % stratified-bootstrap confidence interval."
            " DSAC's MuJoCo preset takes SAC's 2 x 256 ReLU nets; `dsac-t-nets` rows keep the runs of the preset"
            " before it, with DSAC-T's 3 x 256 GELU nets. Those nets were chosen on `hopper`'s seeds 0-4, so"
            " `hopper-heldout` runs the same rows on seeds 5-9."
        ),
        protocols=("pendulum", "idp", "hopper", "hopper-heldout"),
        claims=sum((mujoco_claims(p) for p in ("pendulum", "idp", "hopper", "hopper-heldout")), ()),
    ),
    "rerun/learning": Page(
        title="Learning benchmark, rerun into the archive",
        preamble=(
            "Every protocol of the learning benchmark and its ablations, rerun with its runs archived in"
            " `docs/results/learning_runs/` (each JSON names the commit it ran on). `ablation-pendulum`'s ten-seed"
            " tables from before the archive stand in `../ablation_pendulum.md`. A protocol in progress lists the runs"
            " it still lacks; `python benchmarks/learning.py list --protocols NAME` says how far each has got."
        ),
        protocols=(
            "pendulum",
            "precision-pendulum",
            "order-pendulum",
            "critic-loss-pendulum",
            "idp",
            "critic-loss-idp",
            "hopper",
            "ablation-hopper",
        ),
    ),
    "rerun/controller": Page(
        title="Exponential adaptive controller on Pendulum-v1: gain, band, floor and the scale of V",
        preamble=(
            "The exponential variance-adaptive controller of `pendulum`'s `dsac-exp-adaptive` row with one setting"
            " changed per row, next to that row and the preset. Why these rows and what each controller did per run:"
            " `../exp_adaptive_pendulum.md`."
        ),
        protocols=("controller-pendulum",),
    ),
    "paper": Page(
        title="The paper's tasks: Humanoid-v4 and Swimmer-v4",
        preamble=(
            "`paper-humanoid` and `paper-swimmer` run the paper's Table 2 preset of `hyperparams/dsac.yml` as shipped"
            " (6 envs, one update per rollout step of all six, 5 x 256 GELU nets) with its exponential"
            " variance-adaptive controller, next to the DSAC-T baseline (the same preset without the controller:"
            " automatic alpha), on the paper's four seeds, at 500 000 (Humanoid) and 1 000 000 (Swimmer) env steps"
            " where the paper trains 1.5e6. `humanoid` runs the package's headline line,"
            ' `DSAC("MlpPolicy", "Humanoid-v4")` with the class defaults of its commit (the paper\'s critic loss and'
            " DSAC-T's 3 x 256 GELU nets, the defaults then, and rl-zoo3's 10 000-step warm-up), next to SB3 SAC and"
            " sb3-contrib TQC with rl-zoo3's"
            " Humanoid presets, at one update per env step."
            " `tuning-pendulum` replays the best trial of an Optuna study (`python benchmarks/learning.py tune`) against"
            " the preset on seeds the study never used. Run after those: `paper-humanoid-linear` and"
            " `paper-swimmer-linear` (the paper's linear variance-adaptive rule on the same preset), `humanoid-critic`"
            " after `humanoid`'s dsac seeds diverged (those defaults with the July-2025 critic loss, the class defaults"
            " since, or with DSAC-T's update schedule), and `humanoid-nets` (those defaults with SAC's 2 x 256 ReLU"
            " nets, the class defaults today). The headline line's claims read today's defaults, `humanoid-nets`'s"
            " `dsac-relu-2x256`; the rows that ran before pin the paper's loss and DSAC-T's nets they trained with. The"
            " anchors are the paper's Figures 2-3 and rl-zoo3's published scores, at other"
            " budgets: for scale, not for the verdicts."
        ),
        protocols=(
            "paper-humanoid",
            "paper-swimmer",
            "humanoid",
            "tuning-pendulum",
            "paper-humanoid-linear",
            "paper-swimmer-linear",
            "humanoid-nets",
            "humanoid-critic",
        ),
        claims=(
            Claim(
                "Exponential variance-adaptive alpha beats the DSAC-T baseline",
                "paper-swimmer",
                "exp-adaptive",
                "dsac-t",
                "paper, Fig. 3: about 150 against about 75 at 1.5e6 steps",
            ),
            Claim(
                "Exponential variance-adaptive alpha beats the DSAC-T baseline",
                "paper-humanoid",
                "exp-adaptive",
                "dsac-t",
                "paper, Fig. 2: a higher asymptote at 1.5e6 steps",
            ),
            Claim(
                'DSAC("MlpPolicy", "Humanoid-v4") learns at least as well as SAC',
                "humanoid-nets",
                "dsac-relu-2x256",
                "sac",
                "rl-zoo3: SAC 6 232 at 2e6 steps",
                "humanoid",
            ),
            Claim(
                'DSAC("MlpPolicy", "Humanoid-v4") learns at least as well as TQC',
                "humanoid-nets",
                "dsac-relu-2x256",
                "tqc",
                "rl-zoo3: TQC 7 239 at 2e6 steps",
                "humanoid",
            ),
            Claim(
                'DSAC("MlpPolicy", "Humanoid-v4") with DSAC-T\'s nets (the default before) learns at least as well as SAC',
                "humanoid-critic",
                "dsac-loss-2025",
                "sac",
                "",
                "humanoid",
            ),
            Claim(
                'DSAC("MlpPolicy", "Humanoid-v4") with DSAC-T\'s nets (the default before) learns at least as well as TQC',
                "humanoid-critic",
                "dsac-loss-2025",
                "tqc",
                "",
                "humanoid",
            ),
            Claim(
                'DSAC("MlpPolicy", "Humanoid-v4") with the paper\'s critic loss (the default then) learns at least as'
                " well as SAC",
                "humanoid",
                "dsac",
                "sac",
            ),
            Claim(
                "Linear variance-adaptive alpha beats the DSAC-T baseline",
                "paper-humanoid-linear",
                "lin-adaptive",
                "dsac-t",
                "paper, Fig. 2: the adaptive variants above the baseline",
                "paper-humanoid",
            ),
            Claim(
                "Linear variance-adaptive alpha beats the DSAC-T baseline",
                "paper-swimmer-linear",
                "lin-adaptive",
                "dsac-t",
                "paper, Fig. 3",
                "paper-swimmer",
            ),
            Claim(
                "SAC's 2 x 256 ReLU nets (today's default) learn Humanoid at least as well as DSAC-T's 3 x 256 GELU",
                "humanoid-nets",
                "dsac-relu-2x256",
                "dsac-loss-2025",
                "",
                "humanoid-critic",
            ),
            Claim(
                "The July-2025 critic loss (today's default) learns Humanoid at least as well as the paper's (DSAC-T's nets)",
                "humanoid-critic",
                "dsac-loss-2025",
                "dsac",
                "",
                "humanoid",
            ),
            Claim(
                "DSAC-T's update schedule learns Humanoid at least as well as the default (SAC's), with the paper's loss",
                "humanoid-critic",
                "dsac-t-schedule",
                "dsac",
                "",
                "humanoid",
            ),
            Claim(
                "The tuned settings learn at least as well as the preset on unseen seeds",
                "tuning-pendulum",
                "dsac-tuned",
                "dsac",
            ),
        ),
        first_steps=(
            "the Optuna study, whose best trial is `tuning-pendulum`'s `dsac-tuned` row (it writes"
            " `docs/results/tuning_pendulum.json`, to commit before the runs): `python benchmarks/learning.py tune"
            " --workers 2 -f logs/learning`",
        ),
    ),
}


def page_text(name: str, output: Path) -> str:
    """
    A results page from the archive alone (runs in no folder count), with its figures written to ``output``:
    title, preamble, the claims' verdicts, the rerun commands and each protocol's report. A rerun of
    ``report --page NAME`` reproduces it byte for byte.
    """
    page = PAGES[name]
    protocols = " ".join(page.protocols)
    lines = [f"# {page.title}", "", page.preamble, ""]
    if page.claims:
        lines += ["## The claims", "", claims_table(None, page.claims), ""]
    lines += [
        "## Rerun",
        "",
        *(f"- {step}" for step in page.first_steps),
        f"- the runs (finished runs are skipped, interrupted ones resume from their checkpoints):"
        f" `python benchmarks/learning.py run --protocols {protocols} --workers 2 -f logs/learning`",
        f"- copy finished runs into the archive: `python benchmarks/learning.py collect --protocols {protocols}"
        " -f logs/learning`",
        f"- this page, from the archive: `python benchmarks/learning.py report --page {name}`",
        "",
        "## The protocols",
        "",
    ]
    sections = [report(None, protocol, output) for protocol in page.protocols]  # type: ignore[arg-type]
    return "\n".join(lines) + "\n" + "\n".join(sections)


def study_folder(folder: Path) -> Path:
    """Where :data:`TUNING`'s study keeps its journal storage, its workers' logs and their rl-zoo3 runs."""
    return folder / "tuning-pendulum" / "study"


def study_command(folder: Path, worker: int) -> list[str]:
    """
    One worker of :data:`TUNING`'s study: ``python -m sb3_dsac.train`` (rl-zoo3's train with ``--algo dsac``). Each
    worker has its own ``--seed`` (TUNING's seed plus its number): rl-zoo3 seeds the TPE sampler with it, and two
    workers of one seed sample the same trials.
    """
    spec, study = TUNING, study_folder(folder)
    return [
        sys.executable, "-m", "sb3_dsac.train", "--algo", "dsac", "--env", spec["env"], "-optimize",
        "--n-trials", str(spec["n_trials"]), "--max-total-trials", str(spec["n_trials"]), "--n-jobs", "1",
        "--sampler", "tpe", "--pruner", "median", "--n-startup-trials", str(spec["n_startup_trials"]),
        "-n", str(spec["n_timesteps"]), "--n-evaluations", str(spec["n_evaluations"]),
        "--eval-episodes", str(spec["eval_episodes"]), "--seed", str(spec["seed"] + worker), "--num-threads", "1",
        "--storage", str(study / "study.log"), "--study-name", STUDY_NAME, "-f", str(study / "runs"),
        "--no-optim-plots", "-params", f"critic_loss:{LEGACY_LOSS['critic_loss']!r}",  # the loss it trained with
    ]  # fmt: skip


def tune(folder: Path, workers: int) -> Path:
    """
    Run :data:`TUNING`'s study with ``workers`` processes on one journal storage, then write :data:`STUDY_FILE`: every
    trial (number, state, value, params) and the best one's settings. A rerun tops the study up to its trials: the
    trials a killed worker left RUNNING (a journal file has no heartbeat) are failed first, so that rl-zoo3, which
    counts running trials towards ``--max-total-trials``, runs others in their place.
    """
    import optuna

    from sb3_dsac.dsac.policies import DEFAULT_ACTIVATION_FN
    from sb3_dsac.zoo import convert_dsac_params

    commands = [study_command(folder, worker) for worker in range(workers)]
    storage_path = study_folder(folder) / "study.log"
    storage_path.parent.mkdir(parents=True, exist_ok=True)

    def storage() -> optuna.storages.JournalStorage:
        return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage_path)))

    if storage_path.is_file():
        study = optuna.load_study(study_name=STUDY_NAME, storage=storage())
        for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
            study._storage.set_trial_state_values(trial._trial_id, optuna.trial.TrialState.FAIL)
            print(f"trial {trial.number} was left running by a killed worker: failed, another runs in its place")
    env = with_repository_on_path()
    processes = []
    for worker, command in enumerate(commands):
        with open(storage_path.parent / f"worker{worker}.log", "a") as log:
            processes.append(subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env))
        time.sleep(10)  # the first worker creates the study
    codes = [process.wait() for process in processes]
    if any(codes):
        raise SystemExit(f"a study worker failed ({codes}); see {storage_path.parent}/worker*.log")
    study = optuna.load_study(study_name=STUDY_NAME, storage=storage())
    best = study.best_trial
    record = dict(
        study=study.study_name, commands=[" ".join(command[1:]) for command in commands], **TUNING,
        trials=[dict(number=t.number, state=t.state.name, value=t.value, params=t.params) for t in study.trials],
        best_trial=dict(number=best.number, value=best.value, params=best.params),
        best_hyperparams=convert_dsac_params(best.params),
        # The trials' policy_kwargs name only the widths: the activation is DSAC's default
        activation_fn=DEFAULT_ACTIVATION_FN.__name__,
    )  # fmt: skip
    STUDY_FILE.write_text(json.dumps(record, indent=1) + "\n")
    return STUDY_FILE


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", choices=("run", "report", "list", "collect", "tune"))
    parser.add_argument("--protocols", nargs="+", default=["pendulum", "idp", "hopper"], choices=list(PROTOCOLS))
    parser.add_argument("--rows", nargs="+", default=None, help="only these rows")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="only these seeds")
    parser.add_argument("-f", "--folder", default="logs/learning")
    parser.add_argument("-o", "--output", default="docs/results")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="run: local workers (0: only queue)")
    add_queue_arguments(parser, study_name="learning")
    parser.add_argument(
        "--page", default=None, choices=list(PAGES), help="report: write the results page <output>/<page>.md (archive only)"
    )
    parser.add_argument("--markdown", default=None, help="report: also write the tables to <output>/<this name>")
    parser.add_argument("--title", default="Learning benchmark", help="report: the heading of the markdown file")
    parser.add_argument("--preamble", default="", help="report: text under the heading (what ran, on which commit)")
    parser.add_argument(
        "--commit", default=None, help="collect: the commit the runs ran on (default: the one they recorded, else HEAD)"
    )
    parser.add_argument(
        "--prune-checkpoints",
        action="store_true",
        help="collect: then remove the checkpoints of the finished, archived runs (no budget extension from them)",
    )
    args = parser.parse_args(argv)
    if args.command == "report" and args.page and (args.markdown or args.title != parser.get_default("title")):
        parser.error("--page writes its own file and title: drop --markdown and --title")
    folder = Path(args.folder)
    todo = points(args.protocols, args.rows, args.seeds)
    if args.command == "list":
        for point in todo:
            print(*point, point_status(folder, *point))
    elif args.command == "collect":
        found = [p for p in todo if has_final_model(folder, *p) and not archive_file(*p).is_file()]
        for point in found:
            try:
                print("archived", archive_run(folder, *point, args.commit))
            except RunFailed as error:
                raise SystemExit(f"collect: {error}") from None
        print(f"{len(found)} runs archived")
        for point in todo:
            if archive_file(*point).is_file() and (added := add_missing(folder, *point)):
                print(f"{', '.join(added)} added to", archive_file(*point))
        if args.prune_checkpoints:
            for point in todo:
                if freed := prune_checkpoint(folder, *point):
                    print(f"removed the checkpoint of {' '.join(map(str, point))} ({freed / 2**30:.1f} GiB)")
    elif args.command == "run":
        left = [p for p in todo if not is_finished(folder, *p)]
        print(f"{len(todo) - len(left)} of {len(todo)} runs finished; {len(left)} to go on {args.workers} workers", flush=True)
        failed = run_points(folder, todo, args)
        done = [p for p in left if is_finished(folder, *p)]
        print(f"{len(done)} of {len(left)} runs finished" + (f"; failed: {failed}" if failed else ""))
        if failed:
            raise SystemExit(1)
    elif args.command == "tune":
        print("wrote", tune(folder, args.workers))
    elif args.page:
        path = Path(args.output) / f"{args.page}.md"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(page_text(args.page, path.parent))
        print(f"wrote {path}")
    else:
        output = Path(args.output)
        output.mkdir(parents=True, exist_ok=True)
        sections = [report(folder, protocol, output) for protocol in args.protocols]
        text = f"# {args.title}\n\n" + (args.preamble.strip() + "\n\n" if args.preamble else "") + "\n".join(sections)
        print(text)
        if args.markdown:
            (output / args.markdown).write_text(text)


if __name__ == "__main__":
    main()
