"""Schedule, LR, cosine, waypoint targets, sample filtering, overfitting, exact resume and DDP."""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from _train_helpers import REPO, SGD_LR, SGD_SIZE, TINY, run_fit, tiny_dataset, tiny_labels, tiny_log
from e2e_scale.errors import UserError
from e2e_scale.model.network import TrajectoryModel
from e2e_scale.training import loop, samples, schedule
from e2e_scale.training.checkpoint import load_resume
from e2e_scale.training.data import ResumableBatchSampler, epoch_order

HELPER = Path(__file__).with_name("_train_helpers.py")


def test_linear_epochs_on_the_paper_and_demo_ladders():
    assert schedule.linear_epochs(16, 8192, 2) == 20
    assert schedule.linear_epochs(8192, 8192, 2) == 2
    assert schedule.linear_epochs(512, 8192, 2) == 10
    assert schedule.linear_epochs(0.125, 16, 2) == 16  # k = -3: l - k = 7 doublings
    assert schedule.linear_epochs(16, 16, 2) == 2
    with pytest.raises(UserError, match="power of two"):
        schedule.linear_epochs(24, 8192, 2)


def test_lr_scales_with_the_effective_batch():
    assert schedule.scaled_lr(1024) == pytest.approx(0.001)
    assert schedule.scaled_lr(512) == pytest.approx(0.0005)
    assert schedule.scaled_lr(2048) == pytest.approx(0.002)


def test_cosine_schedule_ends_at_zero():
    model = torch.nn.Linear(2, 2)
    opt, sched = loop.make_optimizer(model, 0.01, 10)
    lrs = []
    for _ in range(10):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(0.01)
    assert all(a > b for a, b in itertools.pairwise(lrs))
    assert opt.param_groups[0]["lr"] == 0.0
    assert opt.param_groups[0]["weight_decay"] == 0.0


def test_warm_up_ramps_the_cosine_and_still_ends_at_zero():
    model = torch.nn.Linear(2, 2)
    opt, sched = loop.make_optimizer(model, 0.01, 10, warmup_steps=4)
    lrs = []
    for _ in range(10):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    cos = [0.01 * 0.5 * (1 + math.cos(math.pi * i / 10)) for i in range(10)]
    assert lrs[:4] == pytest.approx([c * (i + 1) / 4 for i, c in enumerate(cos[:4])])  # ramp x cosine
    assert lrs[4:] == pytest.approx(cos[4:])  # then the paper's cosine, to 0
    assert opt.param_groups[0]["lr"] == 0.0


def test_compute_plan_matches_the_papers_24_hours_on_8_a100():
    plan = schedule.compute_plan([16.0 * 2**i for i in range(10)], 36000, 2, 850, 8)
    top = plan[(plan.hours == 8192) & (plan.schedule == "linear_decreasing")].iloc[0]
    assert top.epochs == 2 and top.wall_hours == pytest.approx(24.1, abs=0.2)
    const = plan[plan.schedule == "constant_compute"]["sample_steps"]
    assert const.nunique() == 1
    assert plan[(plan.hours == 16) & (plan.schedule == "constant_epochs")].iloc[0].epochs == 20


def test_waypoints_are_in_the_ego_frame():
    t = np.arange(0, 6, 0.1)
    for heading in (0.0, 1.0, -2.5):
        x, y = 3 + 10 * t * np.cos(heading), -7 + 10 * t * np.sin(heading)
        w = samples.future_waypoints(
            t, x, y, np.full_like(t, heading), np.array([5]), samples.waypoint_times()
        )
        np.testing.assert_allclose(w[0, :, 0], 10 * samples.waypoint_times(), atol=1e-9)
        np.testing.assert_allclose(w[0, :, 1], 0.0, atol=1e-9)
    # a left-curving path has positive y in the ego frame
    x, y = 20 * np.sin(t / 2), 20 * (1 - np.cos(t / 2))
    w = samples.future_waypoints(t, x, y, t / 2, np.array([0]), samples.waypoint_times())
    assert (w[0, 1:, 1] > 0).all() and w.shape == (1, 15, 2)


def test_samples_exclude_and_count_unlabelled_missing_camera_and_no_future():
    ego, sessions, frames = tiny_log()
    labels = tiny_labels(frames, {("a", 10), ("a", 20)})
    segs = pd.DataFrame({"session_id": ["a", "b"], "start_state": [0, 0], "end_state": [80, 20]})
    s = samples.build_samples(ego, sessions, frames, labels, ["front"], segs)
    # session a: states 0..70 (8), 50+ lack 3 s of future (50, 60, 70); b: 0, 10 both lack future
    assert s.excluded == {"missing_camera": 0, "no_label_row": 0, "unlabelled": 2, "no_future": 5}
    assert sorted(s.table.state_index) == [0, 30, 40]
    np.testing.assert_allclose(s.waypoints[:, -1], [[30.0, 0.0]] * 3, atol=1e-9)
    assert set(s.table.daylight) == {"day"} and set(s.table.surface) == {"dry"}
    two = samples.build_samples(ego, sessions, frames, labels, ["front", "left"], None, ["a"])
    assert two.excluded["missing_camera"] == 1 and 30 not in set(two.table.state_index)
    part = samples.build_samples(ego, sessions, frames, labels, ["front"], segs.assign(end_state=[35, 20]))
    assert sorted(part.table.state_index) == [0, 30]


def test_batch_order_is_resumable_and_shards_across_ranks():
    full = list(ResumableBatchSampler(10, 4, seed=3, start=0, stop=9))
    assert len(full) == 9 and all(len(b) == 4 for b in full)  # 3 steps/epoch, last batch filled up
    assert sorted(np.concatenate(full[:3])[:10].tolist()) == list(range(10))
    np.testing.assert_array_equal(np.concatenate(full[3:6])[:10], epoch_order(10, 4, 3, 1)[:10])
    assert list(ResumableBatchSampler(10, 4, seed=3, start=4, stop=9)) == full[4:]
    r0 = list(ResumableBatchSampler(10, 4, seed=3, start=0, stop=9, rank=0, world=2))
    r1 = list(ResumableBatchSampler(10, 4, seed=3, start=0, stop=9, rank=1, world=2))
    assert [a + b for a, b in zip(r0, r1, strict=True)] == full


def test_tiny_model_overfits_a_handful_of_samples(tmp_path):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = TrajectoryModel(TINY)
    settings = loop.FitSettings(batch_size=8, total_steps=50, lr=2e-3, checkpoint_every=1000, progress=False)
    loop.fit(model, tiny_dataset(8), settings, tmp_path)
    steps = pd.read_json(tmp_path / loop.STEP_LOG, lines=True)
    first, last = steps.loss.iloc[:3].mean(), steps.loss.iloc[-3:].mean()
    assert last < first / 10, (first, last)


def test_killed_run_resumes_to_the_weights_of_an_uninterrupted_run(tmp_path):
    steps = 8
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    killed = subprocess.run(
        [sys.executable, str(HELPER), "fit", str(tmp_path / "a"), str(steps), "5"], env=env
    )
    assert killed.returncode == -9  # SIGKILL at the start of step 5: steps 3 and 4 are lost
    ckpt = load_resume(tmp_path / "a" / loop.CHECKPOINT)  # weights_only, as the loop loads it
    assert ckpt["step"] == 3
    resumed = run_fit(tmp_path / "a", steps)
    straight = run_fit(tmp_path / "b", steps)
    for (name, p), q in zip(resumed.state_dict().items(), straight.state_dict().values(), strict=True):
        assert torch.equal(p, q), name
    logged = [json.loads(ln)["step"] for ln in (tmp_path / "a" / loop.STEP_LOG).read_text().splitlines()]
    assert logged == list(range(steps))
    with pytest.raises(UserError, match="another schedule"):
        run_fit(tmp_path / "a", steps + 2)


def test_nan_loss_stops_with_step_and_sample_ids(tmp_path):
    ds = tiny_dataset(8)
    ds.target[3] = np.nan
    torch.manual_seed(0)
    settings = loop.FitSettings(batch_size=8, total_steps=3, lr=1e-3, checkpoint_every=1, progress=False)
    with pytest.raises(UserError, match=r"loss is nan at step 0; batch samples \["):
        loop.fit(
            TrajectoryModel(TINY), ds, settings, tmp_path, sample_ids=lambda rows: [f"id{r}" for r in rows]
        )
    assert not (tmp_path / loop.CHECKPOINT).exists()


@pytest.mark.slow  # ~15 s: torchrun start-up of two gloo processes
def test_two_process_ddp_matches_one_process(tmp_path):
    """DDP over 2 processes (batch 2 each) against one process with micro-batches of 2 (the same batch-norm
    statistics per chunk) through the whole loop (sampler, no_sync, all-reduce, schedule), with plain SGD:
    at every step, from the same weights, the same reduced gradients, and the same last update. Each step
    of the one process starts from the DDP run's weights of that step: the tiny network's training is
    chaotic (the two summation orders' rounding grows from step to step), so two free-running trajectories
    would test the CPU's rounding, not the loop; from the same weights a difference is one in what the two
    paths compute."""
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "OMP_NUM_THREADS": "1"}
    steps = 4
    ddp = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
        str(HELPER),
        "ddp-sgd",
        str(tmp_path / "ddp"),
        str(steps),
    ]
    done = subprocess.run(ddp, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"torchrun exited {done.returncode}:\n{done.stderr[-4000:]}"
    weights = torch.load(tmp_path / "ddp" / "weights.pt")
    single = run_fit(
        tmp_path / "one",
        steps,
        micro=2,
        lr=SGD_LR,
        sgd=True,
        size=SGD_SIZE,
        replay=tmp_path / "ddp" / "weights.pt",
    )
    two = torch.load(tmp_path / "ddp" / "final-2.pt")
    grads_two = torch.load(tmp_path / "ddp" / "grads.pt")
    grads_one = torch.load(tmp_path / "one" / "grads.pt")
    assert len(grads_one) == len(grads_two) == len(weights) == steps
    for step, (one_step, two_step) in enumerate(zip(grads_one, grads_two, strict=True)):
        for name, g in one_step.items():
            scale = float(g.abs().max())
            assert scale > 0, f"step {step}: {name} has no gradient"
            torch.testing.assert_close(
                two_step[name], g, rtol=1e-4, atol=1e-4 * scale + 1e-12, msg=f"step {step}: {name}"
            )
    for name, p in single.named_parameters():
        # the last update from the same weights, against its own size (the weights are far larger than one
        # step's change), plus the float32 resolution of the weights
        last = weights[-1][name]
        update_one, update_two = p.detach() - last, two[name] - last
        scale = float(update_one.abs().max())
        assert scale > 0, f"{name} did not move"
        resolution = 4 * torch.finfo(torch.float32).eps * float(last.abs().max())
        torch.testing.assert_close(
            update_two, update_one, rtol=1e-3, atol=1e-3 * scale + resolution, msg=name
        )


def test_tensorboard_gets_the_step_log_when_installed(tmp_path):
    pytest.importorskip("tensorboard", reason="tensorboard is optional and not installed here")
    torch.manual_seed(0)
    settings = loop.FitSettings(batch_size=4, total_steps=3, lr=1e-3, checkpoint_every=1000, progress=False)
    loop.fit(TrajectoryModel(TINY), tiny_dataset(4), settings, tmp_path)
    assert list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))


def test_step_function_on_batches_in_memory_is_the_loops_step(tmp_path):
    """train_throughput.py's baseline (a): the same batches through make_step give fit's weights."""
    torch.set_num_threads(1)
    ds = tiny_dataset(8)
    settings = loop.FitSettings(batch_size=4, total_steps=4, lr=1e-3, checkpoint_every=1000, progress=False)
    torch.manual_seed(0)
    fitted = TrajectoryModel(TINY)
    loop.fit(fitted, ds, settings, tmp_path)
    from torch.utils.data import DataLoader

    sampler = ResumableBatchSampler(len(ds), settings.batch_size, settings.seed, 0, settings.total_steps)
    batches = list(DataLoader(ds, batch_sampler=sampler))
    torch.manual_seed(0)
    stepped = TrajectoryModel(TINY).train()
    opt, sched = loop.make_optimizer(stepped, settings.lr, settings.total_steps)
    step = loop.make_step(stepped, opt, sched, settings, torch.device("cpu"))
    losses = [step(b, i) for i, b in enumerate(batches)]
    logged = pd.read_json(tmp_path / loop.STEP_LOG, lines=True)["loss"].tolist()
    assert losses == pytest.approx(logged, rel=1e-6)
    for (name, p), q in zip(fitted.state_dict().items(), stepped.state_dict().values(), strict=True):
        assert torch.equal(p, q), name


def test_the_epoch_floor_lifts_only_the_rungs_the_schedule_leaves_below_it():
    """The paper's m (1 + l - k) with m = 2 on the demo's ladder (top 8 h): 8 h 2 epochs, 4 h 4, 2 h 6;
    `train.min_epochs=4` moves only the 8 h rung, and 0 (the paper's) none."""
    from e2e_scale import study
    from e2e_scale.stages.train import epochs

    sizes = [0.0625 * 2**i for i in range(8)]
    got = {
        (floor, rung): epochs(study.compose([f"dataset={rung}", f"train.min_epochs={floor}"]), sizes)
        for floor in (0.0, 4.0)
        for rung in ("2h", "4h", "8h")
    }
    assert [got[0.0, r] for r in ("2h", "4h", "8h")] == [6.0, 4.0, 2.0]
    assert [got[4.0, r] for r in ("2h", "4h", "8h")] == [6.0, 4.0, 4.0]
