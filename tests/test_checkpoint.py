"""Checkpoints load through torch's restricted unpickler; anything that is not one of ours is refused."""

from __future__ import annotations

import os
import pickle

import pytest
import torch

from _train_helpers import TINY
from e2e_scale.errors import UserError
from e2e_scale.model.network import TrajectoryModel
from e2e_scale.training import checkpoint, loop


class _Evil:
    """A pickle that runs a command when loaded, as a foreign file on a shared folder could."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_published_model_round_trips_with_weights_only(tmp_path):
    torch.manual_seed(0)
    model = TrajectoryModel(TINY)
    checkpoint.save_model(tmp_path / checkpoint.MODEL_FILE, model, {"dataset": "1h", "hours": 1.0})
    loaded, meta = checkpoint.load_trained(tmp_path)
    assert meta == {"dataset": "1h", "hours": 1.0}
    assert loaded.spec == model.spec and not loaded.training
    for (name, p), q in zip(model.state_dict().items(), loaded.state_dict().values(), strict=True):
        assert torch.equal(p, q), name


def test_resume_checkpoint_with_numpy_rng_state_loads(tmp_path):
    path = tmp_path / loop.CHECKPOINT
    payload = {k: 0 for k in checkpoint.RESUME_KEYS} | {"rng": loop.rng_state()}
    loop.save_checkpoint(path, payload)
    state = checkpoint.load_resume(path)
    assert state["rng"]["numpy"][0] == "MT19937" and len(state["rng"]["numpy"][1]) == 624


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_foreign_pickle_is_refused_in_one_line_and_never_runs(tmp_path):
    marker = tmp_path / "ran"
    bad = tmp_path / "model.pt"
    torch.save({"model": _Evil(str(marker)), "spec": {}, "meta": {}}, bad)
    with pytest.raises(UserError) as err:
        checkpoint.load_trained(tmp_path)
    msg = str(err.value)
    assert str(bad) in msg and "not an e2e-scale checkpoint" in msg and "system" in msg
    assert len(msg.splitlines()) == 1
    assert not marker.exists()
    plain = tmp_path / "plain.pkl"  # a raw pickle, not even a torch file
    plain.write_bytes(pickle.dumps(_Evil(str(marker))))
    with pytest.raises(UserError, match=r"plain\.pkl"):
        checkpoint.load_trained(plain)
    assert not marker.exists()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ({"weights": torch.zeros(2)}, "no model, spec, meta"),
        ([1, 2, 3], "no model, spec, meta"),
        (b"not a checkpoint at all", "not an e2e-scale checkpoint"),
    ],
)
def test_other_files_are_refused_naming_the_file(tmp_path, content, message):
    path = tmp_path / "model.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        torch.save(content, path)
    with pytest.raises(UserError, match=message) as err:
        checkpoint.load_trained(path)
    assert str(path) in str(err.value) and len(str(err.value).splitlines()) == 1


def test_missing_checkpoint_names_the_command(tmp_path):
    with pytest.raises(UserError, match="e2e-scale train"):
        checkpoint.load_trained(tmp_path)
