"""BeliefStore.load of files that are not belief stores: one clear ValueError, never pickle."""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from gymnasium import spaces

from cbd_wrappers import BeliefStore


class Boom:
    """Unpickling this would run code: a load that unpickles fails the test loudly."""

    def __reduce__(self) -> Any:
        return (pytest.fail, ("the file was unpickled",))


def write_empty(path: Path) -> None:
    path.write_bytes(b"")


def write_random(path: Path) -> None:
    path.write_bytes(np.random.default_rng(0).bytes(1_000))


def write_foreign_npz(path: Path) -> None:
    with open(path, "wb") as fh:
        np.savez(fh, weights=np.zeros((3, 2)), bias=np.ones(2))


def write_torch(path: Path) -> None:
    torch.save({"w": torch.zeros(2), "boom": Boom()}, path)


def write_zip(path: Path) -> None:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("notes.txt", "hello")


def write_pickle(path: Path) -> None:
    path.write_bytes(pickle.dumps(Boom()))


def write_npy(path: Path) -> None:
    with open(path, "wb") as fh:
        np.save(fh, np.zeros(3))


CASES = [
    (write_empty, "the file is empty"),
    (write_random, "not an npz \\(zip\\) archive"),
    (write_foreign_npz, "an npz of another program \\(no __meta__ header; its arrays: "),
    (write_torch, "a torch.save file"),
    (write_zip, "a zip archive but not an npz \\(members: notes.txt\\)"),
    (write_pickle, "a pickle"),
    (write_npy, "a single numpy array"),
]


@pytest.mark.parametrize(
    ("write", "why"),
    CASES,
    ids=["empty", "random", "foreign-npz", "torch", "zip", "pickle", "npy"],
)
def test_a_file_that_is_not_a_store_gets_one_clear_error(tmp_path: Path, write, why) -> None:
    path = tmp_path / "beliefs.npz"
    write(path)
    with pytest.raises(ValueError) as caught:
        BeliefStore.load(path)
    message = str(caught.value)
    assert message.startswith(f"{str(path)!r} is not a cbd-rl belief store file: ")
    assert pytest.importorskip("re").search(why, message), message
    for advice in ("allow_pickle", "pickle.load"):
        assert advice not in message
    # ...and from a file object too, named by its name (or its type)
    buffer = io.BytesIO(path.read_bytes())
    with pytest.raises(ValueError, match="'BytesIO' is not a cbd-rl belief store file: "):
        BeliefStore.load(buffer)


def test_a_truncated_store_is_reported_as_such(tmp_path: Path) -> None:
    store = BeliefStore(spaces.Box(-1, 1, (2,)), spaces.Discrete(2), n_categories=2, warmup=4)
    store.observe(np.zeros((4, 2), np.float32), np.zeros(4, np.int64))
    good = io.BytesIO()
    store.save(good)
    path = tmp_path / "cut.npz"
    path.write_bytes(good.getvalue()[:300])
    with pytest.raises(ValueError, match="corrupt or truncated"):
        BeliefStore.load(path)


def test_a_missing_file_is_a_value_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cannot read belief store file"):
        BeliefStore.load(tmp_path / "nothing.npz")


def test_a_good_file_object_still_loads_from_its_position() -> None:
    store = BeliefStore(spaces.Box(-1, 1, (2,)), spaces.Discrete(2), n_categories=2, warmup=4)
    store.observe(np.zeros((4, 2), np.float32), np.zeros(4, np.int64))
    buffer = io.BytesIO()
    store.save(buffer)
    buffer.seek(0)
    assert BeliefStore.load(buffer).n_observed == 4
