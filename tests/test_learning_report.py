"""The learning benchmark's scoring: rliable's IQM and its bootstrap interval, and the run layout it reads."""

import json
import shutil
import zipfile

import numpy as np
import pytest
import yaml
from torch import nn

from benchmarks.learning import (
    AFTER_THE_2025_DEFAULT,
    ARCHIVE,
    LEGACY_LOSS,
    PROTOCOLS,
    RANGE_SEEDS,
    ROOT,
    STUDY_FILE,
    iqm_with_ci,
    points,
    run_folder,
    small_sample_note,
    table_rows,
)
from sb3_dsac.common.gaussian import DEFAULT_CRITIC_LOSS, LEGACY_CRITIC_LOSS
from sb3_dsac.dsac.policies import DEFAULT_ACTIVATION_FN, DEFAULT_NET_ARCH, DSAC_T_ACTIVATION_FN, DSAC_T_NET_ARCH


def write_run(folder, protocol, row, seed, results, finished=True):
    """A run folder as grid_point leaves it: ``evaluations.npz`` (one row of ``results`` per evaluation, every
    ``eval_freq`` steps) and, when ``finished``, the final model's file."""
    spec = PROTOCOLS[protocol]
    run = run_folder(folder, protocol, row, seed)
    run.mkdir(parents=True, exist_ok=True)
    steps = np.arange(1, len(results) + 1) * spec.eval_freq
    np.savez(run / "evaluations.npz", timesteps=steps, results=results, ep_lengths=np.ones_like(results))
    if finished:
        with zipfile.ZipFile(run / f"{spec.env}.zip", "w") as model:  # a whole zip: a truncated one is no final model
            model.writestr("data", "{}")
    return run


def test_iqm_is_the_mean_of_the_middle_half_with_an_interval_around_it():
    scores = np.arange(1.0, 9.0)  # IQM of 1..8: the mean of 3, 4, 5, 6
    iqm, low, high = iqm_with_ci(scores, reps=2000)
    assert iqm == pytest.approx(4.5)
    assert low < 4.5 < high and 1.0 <= low and high <= 8.0
    # A single outlier barely moves the IQM
    assert iqm_with_ci(np.append(scores[:-1], 1e6), reps=200)[0] == pytest.approx(4.5)


@pytest.mark.parametrize("n_seeds", [1, 3, 4, 5, 10])
def test_the_interval_is_rliables_iqm_of_each_resample_to_the_last_digit(n_seeds):
    """The resamples' IQMs in one trim_mean are rliable's ``aggregate_iqm`` of each: the archived pages read the same."""
    from rliable import metrics

    scores = np.random.default_rng(n_seeds).normal(300.0, 100.0, size=n_seeds)
    generator, runs = np.random.default_rng(7), scores.reshape(-1, 1)
    draws = [metrics.aggregate_iqm(runs[generator.choice(n_seeds, runs.shape), 0]) for _ in range(400)]
    low, high = np.percentile(draws, [2.5, 97.5])
    assert iqm_with_ci(scores, reps=400, seed=7) == (metrics.aggregate_iqm(scores), low, high)


@pytest.mark.parametrize("n_seeds", [2, 3, 4, 5, 6])
def test_the_interval_of_four_seeds_or_fewer_is_their_range_as_the_note_says(n_seeds):
    scores = np.random.default_rng(n_seeds).normal(300.0, 100.0, size=n_seeds)
    iqm, low, high = iqm_with_ci(scores)
    assert ((low, high) == (scores.min(), scores.max())) == (n_seeds <= RANGE_SEEDS)
    assert (iqm == pytest.approx(scores.mean())) == (n_seeds <= 3)
    note = small_sample_note([10, n_seeds, 0])  # a cell without runs does not count
    assert (note != "") == (n_seeds <= RANGE_SEEDS)
    assert not note or f"here {n_seeds} in the smallest cell" in note


def test_the_interval_is_the_same_on_every_call_and_moves_with_the_seed():
    # A regenerated report must not move its CI ends: five Hopper-like scores, whose bootstrap has many distinct draws
    scores = np.array([558.0, 779.0, 560.0, 10.0, 1347.0])
    first = iqm_with_ci(scores, reps=500)
    assert all(iqm_with_ci(scores, reps=500) == first for _ in range(3))
    np.random.seed(1)  # rliable's own bootstrap draws from numpy's global generator: this one must not
    assert iqm_with_ci(scores, reps=500) == first
    assert iqm_with_ci(scores, reps=500, seed=1)[0] == first[0]
    assert any(iqm_with_ci(scores, reps=500, seed=seed)[1:] != first[1:] for seed in (1, 2, 3))


def test_every_protocol_names_rows_the_report_can_find():
    for name, spec in PROTOCOLS.items():
        for source, row, line in table_rows(name):
            assert row in PROTOCOLS[source].rows and PROTOCOLS[source].env == spec.env
            assert line.algo in ("dsac", "sac", "tqc")
        assert max(spec.budgets) == spec.n_timesteps and all(b % spec.eval_freq == 0 for b in spec.budgets)
        assert not spec.pooled_with or "dsac" in spec.rows  # the pooled table compares each row with dsac
        for other in spec.pooled_with:
            assert all(PROTOCOLS[other].rows.get(row) == line for row, line in spec.rows.items())
            assert PROTOCOLS[other].env == spec.env and PROTOCOLS[other].n_timesteps == spec.n_timesteps
            assert not set(spec.seeds) & set(PROTOCOLS[other].seeds)


def test_runs_are_ordered_seed_by_seed_in_their_own_folders(tmp_path):
    todo = points(["idp"], None, None)
    rows = ["dsac", "sac", "tqc", "dsac-t-nets"]
    assert todo[:4] == [("idp", row, 0) for row in rows] and todo[4] == ("idp", "dsac", 1) and len(todo) == 20
    folder = run_folder(tmp_path, "idp", "tqc", 3)
    assert folder == tmp_path / "idp" / "InvertedDoublePendulum-v4" / "tqc" / "seed3" / "tqc" / "InvertedDoublePendulum-v4_1"


def test_a_finished_run_is_archived_and_still_counts_when_its_folder_is_gone(tmp_path, monkeypatch):
    import benchmarks.learning as learning

    monkeypatch.setattr(learning, "ARCHIVE", tmp_path / "archive")
    folder = tmp_path / "logs"
    results = np.linspace(100.0, 9000.0, 10)[:, None] + np.arange(10.0)  # 10 evaluations of 10 episodes, to 50k
    write_run(folder, "idp", "dsac", 2, results, finished=False)
    assert not learning.is_finished(folder, "idp", "dsac", 2)  # no final model yet: still running
    write_run(folder, "idp", "dsac", 2, results)
    assert learning.is_finished(folder, "idp", "dsac", 2)
    assert learning.scores_at(folder, "idp", "dsac", 50_000) == pytest.approx([9004.5])

    learning.main(["collect", "--protocols", "idp", "-f", str(folder), "--commit", "abc1234"])
    archived = learning.archive_file("idp", "dsac", 2)
    assert archived == tmp_path / "archive" / "idp" / "InvertedDoublePendulum-v4" / "dsac" / "seed2.json"
    shutil.rmtree(folder)
    assert learning.is_finished(folder, "idp", "dsac", 2) and not learning.is_finished(folder, "idp", "dsac", 3)
    assert learning.scores_at(folder, "idp", "dsac", 50_000) == pytest.approx([9004.5])
    assert learning.scores_at(folder, "idp", "dsac", 20_000) == pytest.approx([results[3].mean()])
    assert json.loads(archived.read_text())["commit"] == "abc1234"


def test_a_run_is_archived_under_the_commit_its_processes_ran(tmp_path, monkeypatch):
    """The label comes from the run (grid_point records each process's commit), not from whoever collects it."""
    import benchmarks.learning as learning

    monkeypatch.setattr(learning, "ARCHIVE", tmp_path / "archive")
    folder = tmp_path / "logs"
    results = np.full((10, 10), 500.0)

    def trained_on(seed, *commits):
        run = write_run(folder, "idp", "dsac", seed, results)
        processes = [dict(step=25_000 * i, cpu="test", capability="AVX2", torch="2", commit=c) for i, c in enumerate(commits)]
        (run / "trace.json").write_text(json.dumps(dict(records=[], train_episodes={}, processes=processes)))

    def collect(seed, *commit):
        learning.main(["collect", "--protocols", "idp", "--seeds", str(seed), "-f", str(folder), *commit])
        return json.loads(learning.archive_file("idp", "dsac", seed).read_text())["commit"]

    trained_on(0, "1234abc", "1234abc")
    assert collect(0) == "1234abc"  # not this checkout's
    trained_on(1, "1234abc")
    with pytest.raises(SystemExit, match=r"idp dsac seed 1: its processes ran on 1234abc, not on 9999999 \(--commit\)"):
        collect(1, "--commit", "9999999")
    assert not learning.archive_file("idp", "dsac", 1).exists()
    # resumed on other code: which commit labels it is for whoever resumed it to say, among those it ran
    trained_on(2, "1234abc", "5678def")
    with pytest.raises(SystemExit, match=r"ran on 1234abc, 5678def: name the one to archive it under with --commit"):
        collect(2)
    assert collect(2, "--commit", "5678def") == "5678def"
    # a trace written before grid_point recorded commits: --commit as before
    write_run(folder, "idp", "dsac", 3, results)
    assert collect(3, "--commit", "abc1234") == "abc1234"


def test_list_says_how_far_a_stopped_run_got_and_where_it_resumes(tmp_path, monkeypatch, capsys):
    from stable_baselines3 import SAC

    import benchmarks.learning as learning

    monkeypatch.setattr(learning, "ARCHIVE", tmp_path / "archive")
    folder = tmp_path / "logs"
    run = write_run(folder, "idp", "sac", 1, np.arange(70.0).reshape(7, 10), finished=False)  # evaluated to 35k
    (run / "checkpoint").mkdir()
    model = SAC("MlpPolicy", "Pendulum-v1", buffer_size=100)
    model.num_timesteps = 25_000
    model.save(run / "checkpoint" / "model.zip")  # what grid_point's checkpoint writes

    assert learning.point_status(folder, "idp", "sac", 1) == (
        "part-way: evaluated to 35,000 of 50,000 steps (return 64.5 there), resumes from its checkpoint at 25,000"
    )
    assert learning.point_status(folder, "idp", "sac", 2) == "to do"
    (run / "checkpoint" / "model.zip").unlink()
    assert learning.point_status(folder, "idp", "sac", 1).endswith("restarts (no checkpoint)")
    learning.main(["list", "--protocols", "idp", "--rows", "sac", "--seeds", "1", "2", "-f", str(folder)])
    assert capsys.readouterr().out.splitlines() == [
        "idp sac 1 part-way: evaluated to 35,000 of 50,000 steps (return 64.5 there), restarts (no checkpoint)",
        "idp sac 2 to do",
    ]


def test_a_truncated_final_model_is_part_way_and_collect_leaves_it(tmp_path, monkeypatch, capsys):
    import benchmarks.learning as learning

    monkeypatch.setattr(learning, "ARCHIVE", tmp_path / "archive")
    folder = tmp_path / "logs"
    run = write_run(folder, "idp", "sac", 1, np.arange(70.0).reshape(7, 10), finished=False)  # evaluated to 35k
    (run / "InvertedDoublePendulum-v4.zip").write_bytes(b"PK\x03\x04")  # a process killed while rl-zoo3 wrote it
    assert not learning.has_final_model(folder, "idp", "sac", 1)
    assert learning.point_status(folder, "idp", "sac", 1).startswith("part-way: evaluated to 35,000 of 50,000 steps")
    learning.main(["collect", "--protocols", "idp", "--rows", "sac", "--seeds", "1", "-f", str(folder), "--commit", "abc1234"])
    assert "0 runs archived" in capsys.readouterr().out and not learning.archive_file("idp", "sac", 1).is_file()


def test_the_small_sample_note_counts_the_training_tables_cells(tmp_path, monkeypatch):
    """idp's evaluation cells have 5 seeds each, its training table 2 for sac (the seeds whose training episodes were kept)."""
    import benchmarks.learning as learning

    for plot in ("plot_curves", "plot_traces", "plot_critics"):
        monkeypatch.setattr(learning, plot, lambda *args: False)
    assert len(learning.training_scores(None, "idp", "sac")[0]) == 2
    assert learning.small_sample_note([len(learning.final_scores(None, "idp", row)) for row in ("dsac", "sac")]) == ""
    assert "With 4 seeds or fewer (here 2 in the smallest cell)" in learning.report(None, "idp", tmp_path)


def test_in_progress_lists_the_unfinished_runs_of_rows_shown_from_other_protocols(monkeypatch):
    """paper-swimmer-linear's tables show paper-swimmer's rows: a seed missing there is listed too."""
    import benchmarks.learning as learning

    real = learning.run_record
    monkeypatch.setattr(
        learning,
        "run_record",
        lambda folder, protocol, row, seed: (
            None if (protocol, row, seed) == ("paper-swimmer", "dsac-t", 1) else real(folder, protocol, row, seed)
        ),
    )
    assert "- dsac-t (paper-swimmer) seed 1" in learning.status_lines(None, "paper-swimmer-linear")


def test_the_final_window_averages_each_seeds_last_evaluations(tmp_path, monkeypatch):
    import benchmarks.learning as learning

    monkeypatch.setattr(learning, "ARCHIVE", tmp_path / "archive")
    folder = tmp_path / "logs"
    for seed, last in ((0, 10.0), (1, 900.0)):
        returns = np.full(20, 600.0)  # every 5 000 steps to 100 000
        returns[-1] = last  # seed 0 falls at its last evaluation
        write_run(folder, "hopper", "dsac", seed, returns[:, None])
    assert PROTOCOLS["hopper"].final_window == 3
    assert learning.scores_at(folder, "hopper", "dsac", 100_000) == pytest.approx([10.0, 900.0])
    assert learning.final_scores(folder, "hopper", "dsac") == pytest.approx([(1200 + 10) / 3, (1200 + 900) / 3])
    text = learning.report(folder, "hopper", tmp_path / "out")
    header = next(line for line in text.splitlines() if line.startswith("| row | what it changes |"))
    assert "| mean of 90,000-100,000 |" in header
    assert "**In progress**: 2 of 20 runs of these tables finished" in text  # the 18 others are listed as not finished
    assert "last 3 evaluations (90,000 to 100,000 steps)" in text
    # A finished run with a gap at a budget column is an error naming it, not a column of one seed fewer
    gappy = write_run(folder, "hopper", "dsac", 2, np.full((20, 1), 600.0))
    with np.load(gappy / "evaluations.npz") as data:
        kept = data["timesteps"] != 50_000
        np.savez(gappy / "evaluations.npz", **{key: data[key][kept] for key in data.files})
    with pytest.raises(ValueError, match="hopper dsac seed 2: no evaluation at 50,000 steps"):
        learning.scores_at(folder, "hopper", "dsac", 50_000)


def test_training_episodes_of_a_resumed_run_keep_the_steps_each_process_trained_last(tmp_path):
    from benchmarks.learning import monitor_episodes

    # Three processes: to 30k (checkpoint at 25k), resumed at 25k to 55k (checkpoint at 50k), resumed at 50k
    # to the end (100k, the last episode unfinished); 1000-step episodes whose return is the process number
    segments = [(1, 30), (2, 30), (3, 49)]
    lines = ['#{"t_start": 0.0, "env_id": "Hopper-v4"}', "r,l,t"]
    for process, n_episodes in segments:
        lines += [f"{process},1000,{10.0 * (k + 1)}" for k in range(n_episodes)]  # each process's clock from 0
    (tmp_path / "0.monitor.csv").write_text("\n".join(lines) + "\n")
    episodes = monitor_episodes(tmp_path, n_timesteps=100_000, checkpoint_freq=25_000)
    assert episodes["end_step"] == list(range(1000, 100_000, 1000))
    assert episodes["returns"] == [1.0] * 25 + [2.0] * 25 + [3.0] * 49
    assert monitor_episodes(tmp_path / "missing", 100_000, 25_000) is None


def test_training_scores_average_the_episodes_of_the_final_window(tmp_path, monkeypatch):
    import benchmarks.learning as learning

    monkeypatch.setattr(learning, "ARCHIVE", tmp_path / "archive")
    folder = tmp_path / "logs"
    run = write_run(folder, "hopper", "sac", 0, np.ones((20, 10)))
    returns = [100.0] * 90 + [700.0] * 9 + [300.0]  # 1000-step episodes: the last 10 end in (90k, 100k]
    rows = ["#{}", "r,l,t"] + [f"{r},1000,{k + 1}" for k, r in enumerate(returns)]
    (run / "0.monitor.csv").write_text("\n".join(rows) + "\n")
    assert learning.training_scores(folder, "hopper", "sac")[0] == pytest.approx([(9 * 700 + 300) / 10])
    # Archived without its training episodes (as before they were kept): collect adds them, and they outlive the folder
    learning.main(["collect", "--protocols", "hopper", "--rows", "sac", "-f", str(folder), "--commit", "abc1234"])
    record = json.loads(learning.archive_file("hopper", "sac", 0).read_text())
    del record["train_episodes"]
    learning.archive_file("hopper", "sac", 0).write_text(json.dumps(record))
    learning.main(["collect", "--protocols", "hopper", "--rows", "sac", "-f", str(folder)])
    assert len(json.loads(learning.archive_file("hopper", "sac", 0).read_text())["train_episodes"]["returns"]) == 100
    shutil.rmtree(folder)
    assert learning.training_scores(folder, "hopper", "sac")[0] == pytest.approx([(9 * 700 + 300) / 10])
    assert "| sac | 660 [660, 660] | 10-10 | 1 |" in learning.training_table(folder, "hopper")
    # A seed none of whose episodes ended in the window (one episode from 80k to the end, unfinished) is left out,
    # not scored nan
    run = write_run(folder, "hopper", "sac", 1, np.ones((20, 10)))
    rows = ["#{}", "r,l,t"] + [f"100.0,1000,{k + 1}" for k in range(80)]
    (run / "0.monitor.csv").write_text("\n".join(rows) + "\n")
    scores, counts = learning.training_scores(folder, "hopper", "sac")
    assert scores == pytest.approx([(9 * 700 + 300) / 10]) and counts.tolist() == [10]


def test_the_hopper_rows_that_share_runs_have_the_same_settings():
    # hopper's dsac row (seeds 0-4) is archived from ablation-hopper's relu-2x256 runs, which ran (143f689) on the
    # MuJoCo preset below with that row's override: today's preset must be exactly that, and the row add nothing
    mujoco_defaults_then = {"n_timesteps": 1e6, "policy": "MlpPolicy", "learning_starts": 10000}
    presets = yaml.safe_load((ROOT / "hyperparams" / "dsac.yml").read_text())
    relu = PROTOCOLS["ablation-hopper"].rows["relu-2x256"].params
    for env in ("Hopper-v4", "InvertedDoublePendulum-v4"):
        assert {**presets[env], **LEGACY_LOSS} == {**mujoco_defaults_then, **relu}  # both pin the loss default then
    assert PROTOCOLS["hopper"].rows["dsac"].params == LEGACY_LOSS
    # dsac-t-nets (the runs of the preset then) and loss-2025 (run then) have DSAC-T's nets, DSAC's class default then
    t_nets = PROTOCOLS["hopper"].rows["dsac-t-nets"].params
    assert eval(t_nets["policy_kwargs"], {"nn": nn}) == dict(
        net_arch=list(DSAC_T_NET_ARCH), activation_fn=DSAC_T_ACTIVATION_FN
    )
    assert PROTOCOLS["idp"].rows["dsac-t-nets"].params == t_nets
    assert PROTOCOLS["ablation-hopper"].rows["loss-2025"].params["policy_kwargs"] == t_nets["policy_kwargs"]


#: The archived rows that trained with the July-2025 loss before it was the default (they name it)
TRAINED_WITH_THE_2025_LOSS = {
    ("critic-loss-pendulum", "dsac-loss-2025"),
    ("critic-loss-idp", "dsac-loss-2025"),
    ("ablation-hopper", "loss-2025"),
    ("humanoid-critic", "dsac-loss-2025"),
}


def test_a_rerun_of_an_archived_row_trains_with_the_critic_loss_its_runs_trained_with():
    # The runs archived before the July-2025 loss became the default trained with the paper's: a rerun of their
    # row that left the loss to today's default would train something else under the same name
    assert LEGACY_LOSS == {"critic_loss": LEGACY_CRITIC_LOSS} and DEFAULT_CRITIC_LOSS != LEGACY_CRITIC_LOSS
    presets = yaml.safe_load((ROOT / "hyperparams" / "dsac.yml").read_text())
    checked = set()
    for record in ARCHIVE.glob("*/*/*/seed*.json"):
        protocol, env, row = record.relative_to(ARCHIVE).parts[:3]
        line = PROTOCOLS[protocol].rows[row]
        if line.algo != "dsac" or line.params.get("critic_type", "gaussian") != "gaussian":
            continue
        preset = yaml.safe_load((ROOT / "benchmarks" / "hyperparams" / line.conf).read_text()) if line.conf else presets
        settings = {**preset[env], **line.params}
        trained = (
            DEFAULT_CRITIC_LOSS
            if protocol in AFTER_THE_2025_DEFAULT or (protocol, row) in TRAINED_WITH_THE_2025_LOSS
            else LEGACY_CRITIC_LOSS
        )
        assert settings.get("critic_loss", DEFAULT_CRITIC_LOSS) == trained, (protocol, row)
        checked.add((protocol, row))
    # every kind of row is among them: the class defaults' (humanoid), the presets' (hopper, the paper's), the 2025's
    assert {
        ("humanoid", "dsac"),
        ("hopper", "dsac"),
        ("paper-humanoid", "dsac-t"),
        ("humanoid-critic", "dsac-loss-2025"),
    } <= checked
    # and the row run after the change takes today's default
    assert "critic_loss" not in PROTOCOLS["humanoid-nets"].rows["dsac-relu-2x256"].params


def test_a_rerun_of_an_archived_row_builds_the_nets_its_runs_built():
    # Every archived DSAC run trained before DSAC took SAC's nets; a row that left a net setting to the class default
    # would build another net today under the same name: each names both, from its preset or its own
    presets = yaml.safe_load((ROOT / "hyperparams" / "dsac.yml").read_text())
    checked = set()
    for record in ARCHIVE.glob("*/*/*/seed*.json"):
        protocol, env, row = record.relative_to(ARCHIVE).parts[:3]
        line = PROTOCOLS[protocol].rows[row]
        if line.algo != "dsac":
            continue
        preset = yaml.safe_load((ROOT / "benchmarks" / "hyperparams" / line.conf).read_text()) if line.conf else presets
        nets = {**preset[env], **line.params}.get("policy_kwargs", {})
        nets = eval(nets, {"nn": nn}) if isinstance(nets, str) else nets
        assert {"net_arch", "activation_fn"} <= set(nets), (protocol, row)
        checked.add((protocol, row))
    assert {("humanoid", "dsac"), ("pendulum", "dsac"), ("tuning-pendulum", "dsac-tuned"), ("hopper", "dsac")} <= checked
    # The class defaults' rows and the Pendulum-v1 preset name DSAC-T's nets, the default then; the row that decided
    # the default names today's; the tuned row the activation its study's trials built (a study recording none: GELU)
    dsac_t = dict(net_arch=list(DSAC_T_NET_ARCH), activation_fn=DSAC_T_ACTIVATION_FN)
    for protocol, row in (("humanoid", "dsac"), ("humanoid-critic", "dsac-loss-2025"), ("humanoid-critic", "dsac-t-schedule")):
        assert eval(PROTOCOLS[protocol].rows[row].params["policy_kwargs"], {"nn": nn}) == dsac_t
    assert eval(presets["Pendulum-v1"]["policy_kwargs"], {"nn": nn}) == dsac_t
    today = dict(net_arch=list(DEFAULT_NET_ARCH), activation_fn=DEFAULT_ACTIVATION_FN)
    assert eval(PROTOCOLS["humanoid-nets"].rows["dsac-relu-2x256"].params["policy_kwargs"], {"nn": nn}) == today
    study = json.loads(STUDY_FILE.read_text())
    activation = getattr(nn, study["activation_fn"]) if "activation_fn" in study else DSAC_T_ACTIVATION_FN
    tuned = eval(PROTOCOLS["tuning-pendulum"].rows["dsac-tuned"].params["policy_kwargs"], {"nn": nn})
    assert tuned == dict(study["best_hyperparams"]["policy_kwargs"], activation_fn=activation)


def test_the_pooled_table_scores_each_row_over_the_seeds_of_both_protocols(tmp_path, monkeypatch):
    import benchmarks.learning as learning

    monkeypatch.setattr(learning, "ARCHIVE", tmp_path / "archive")
    folder = tmp_path / "logs"
    finals = {("hopper", 0): (800.0, 300.0), ("hopper", 1): (1200.0, 900.0), ("hopper-heldout", 5): (400.0, 1000.0)}
    for (protocol, seed), (dsac, sac) in finals.items():
        for row, last in (("dsac", dsac), ("sac", sac)):
            write_run(folder, protocol, row, seed, np.full((20, 1), last))
    assert PROTOCOLS["hopper-heldout"].pooled_with == ("hopper",)
    lines = learning.pooled_table(folder, "hopper-heldout").splitlines()
    assert "seeds [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]" in lines[0]
    dsac, sac = (np.array([finals[key][i] for key in finals]) for i in (0, 1))
    by_row = {line.split(" | ")[0][2:]: line.split(" | ")[1:] for line in lines[4:]}
    assert set(by_row) == {"dsac", "sac"}  # tqc has no run
    assert by_row["dsac"][0] == "{:.0f} [{:.0f}, {:.0f}]".format(*iqm_with_ci(dsac))
    assert by_row["sac"][0] == "{:.0f} [{:.0f}, {:.0f}]".format(*iqm_with_ci(sac))
    # of the 9 pairs: 800 beats sac's 300; 1200 beats 300, 900 and 1000; 400 beats 300
    assert by_row["sac"][3] == f"{(1 + 3 + 1) / 9:.2f}"
    assert by_row["dsac"][3] == "-" and by_row["sac"][4] == "3 |"
    assert "| P(a dsac seed beats one of the row's) at 100,000 | seeds |" in lines[2]
    assert lines[4:] and "Pooled over" in learning.report(folder, "hopper-heldout", tmp_path / "out")


def write_tensorboard(run, values: dict[int, float], algo="DSAC", with_min=False):
    """One process's tensorboard log beside ``run`` as grid_point's SB3 logger writes it: ``train/q_mean`` (and
    ``train/return_std``, its tenth, and with ``with_min`` ``train/return_std_min``, its hundredth) dumped at each
    step of ``values``."""
    from stable_baselines3.common.logger import configure

    logger = configure(str(run.parent.parent / "tb" / "Humanoid-v4" / f"{algo}_1"), ["tensorboard"])
    for step, value in values.items():
        logger.record("train/q_mean", value)
        logger.record("train/return_std", value / 10)
        if with_min:
            logger.record("train/return_std_min", value / 100)
        logger.dump(step)
    logger.close()


def test_the_archive_keeps_the_critics_of_every_process_and_collect_adds_them_to_older_records(tmp_path, monkeypatch):
    import benchmarks.learning as learning

    monkeypatch.setattr(learning, "ARCHIVE", tmp_path / "archive")
    folder = tmp_path / "logs"
    run = write_run(folder, "humanoid", "dsac", 0, np.full((10, 10), 70.0))
    write_tensorboard(run, {step: 1.0 * step for step in range(300, 4000, 300)})  # killed after its checkpoint at 2 000
    # resumed there by a DSAC that logs the batch's smallest std, trained on
    write_tensorboard(run, {step: -1.0 * step for step in range(2000, 6000, 500)}, with_min=True)
    scalars = learning.critic_scalars(run)
    # the last value of each 1 000-step span; from 2 000 on the second process's
    assert scalars["train/q_mean"] == [[900, 900.0], [1800, 1800.0], [2500, -2500.0], [3500, -3500.0],
                                       [4500, -4500.0], [5500, -5500.0]]  # fmt: skip
    assert [value for _, value in scalars["train/return_std"]] == [90.0, 180.0, -250.0, -350.0, -450.0, -550.0]
    assert scalars["train/return_std_min"] == [[2500, -25.0], [3500, -35.0], [4500, -45.0], [5500, -55.0]]
    older = write_run(folder, "humanoid", "dsac", 1, np.full((10, 10), 70.0))
    write_tensorboard(older, {1000: 5.0})
    assert set(learning.critic_scalars(older)) == {"train/q_mean", "train/return_std"}  # as archived before
    sac = write_run(folder, "humanoid", "sac", 0, np.full((10, 10), 70.0))
    assert learning.critic_scalars(sac) is None  # no log
    write_tensorboard(sac, {}, algo="SAC")
    assert learning.critic_scalars(sac) is None  # a log without DSAC's keys
    assert not learning.logs_critic("humanoid", "sac")
    assert "critic" not in learning.folder_record(folder, "humanoid", "sac", 0, "")  # SAC's log is not read

    # an archive record written before the archive kept the critics gets them from the same run's folder
    learning.main(["collect", "--protocols", "humanoid", "--rows", "dsac", "--seeds", "0", "-f", str(folder)])
    archived = learning.archive_file("humanoid", "dsac", 0)
    record = json.loads(archived.read_text())
    assert record["critic"] == scalars
    del record["critic"]
    archived.write_text(json.dumps(record))
    assert learning.add_missing(folder, "humanoid", "dsac", 0) == ["critic"]
    assert json.loads(archived.read_text())["critic"] == scalars
    assert learning.add_missing(folder, "humanoid", "dsac", 0) == []
    assert learning.record_part(None, "humanoid", "dsac", 0, "critic") == scalars
    assert learning.plot_critics(None, "humanoid", tmp_path / "critic.png") and (tmp_path / "critic.png").stat().st_size
    assert not learning.plot_critics(None, "idp", tmp_path / "none.png")


def test_collect_prunes_the_checkpoints_of_archived_runs_only(tmp_path, monkeypatch, capsys):
    import benchmarks.learning as learning

    monkeypatch.setattr(learning, "ARCHIVE", tmp_path / "archive")
    folder = tmp_path / "logs"
    results = np.full((10, 10), 70.0)
    done = write_run(folder, "humanoid", "dsac", 0, results)
    running = write_run(folder, "humanoid", "sac", 0, results[:4], finished=False)
    for run in (done, running):
        (run / "checkpoint").mkdir()
        (run / "checkpoint" / "replay_buffer.pkl").write_bytes(b"x" * 4096)
    (done / "checkpoint_old").mkdir()  # a swap a kill interrupted
    (done / "checkpoint_old" / "model.zip").write_bytes(b"x" * 1024)

    learning.main(["collect", "--protocols", "humanoid", "-f", str(folder)])  # without the flag: kept
    assert (done / "checkpoint").is_dir()
    learning.main(["collect", "--protocols", "humanoid", "-f", str(folder), "--prune-checkpoints"])
    assert not (done / "checkpoint").exists() and not (done / "checkpoint_old").exists()
    assert (done / "Humanoid-v4.zip").is_file() and (done / "evaluations.npz").is_file()
    assert (running / "checkpoint" / "replay_buffer.pkl").is_file()  # part-way: its checkpoint is how it resumes
    assert "removed the checkpoint of humanoid dsac 0 (0.0 GiB)" in capsys.readouterr().out
    assert learning.prune_checkpoint(folder, "humanoid", "dsac", 0) == 0
