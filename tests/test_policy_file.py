"""The policy file (lfo/io/policy_file.py, docs/data.md): the weights exactly as trained,
no pickles, the same bytes for the same arrays, and every bad file refused in one line
naming the file and the problem."""
import dataclasses
import io
import json
import re

import numpy as np
import pytest

from lfo.io.policy_file import FORMAT, PolicyFileError, encode_policy, read_policy
from lfo.learning.imitator import TRAIN, VALIDATION, MLPPolicy, feature_names, features, layout_from_config, \
    save_policy, train_policy
from lfo.world.controllers import CONTROLLERS


@pytest.fixture(scope="module")
def trained(cfg, tmp_path_factory):
    layout = layout_from_config(cfg)
    rng = np.random.default_rng(4)
    X = features(layout, rng.uniform(-1, 1, (500, 5, 2)), rng.uniform(-1, 1, (500, 3, 2)), rng.integers(-1, 5, 500))
    res = train_policy(X, rng.integers(0, 5, 500), np.where(np.arange(500) % 5 == 0, VALIDATION, TRAIN),
                       dataclasses.replace(cfg.train, epochs=2), len(CONTROLLERS))
    path = tmp_path_factory.mktemp("policy") / "policy.npz"
    save_policy(path, res, layout, cfg.train, "imm")
    return path, res, layout, X


def _entries(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _npz(entries: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **entries)
    return buf.getvalue()


def test_the_file_holds_the_trained_weights_exactly_and_no_pickle(cfg, trained):
    path, res, layout, X = trained
    z = _entries(path)  # allow_pickle=False: any object array would raise here
    linear = [m for m in res.model if hasattr(m, "weight")]
    assert sorted(z) == sorted(["meta", "mean", "std", *(f"{k}{i}" for i in range(len(linear)) for k in "Wb")])
    for i, m in enumerate(linear):
        assert z[f"W{i}"].dtype == np.float32 and z[f"b{i}"].dtype == np.float32
        np.testing.assert_array_equal(z[f"W{i}"], m.weight.detach().numpy())
        np.testing.assert_array_equal(z[f"b{i}"], m.bias.detach().numpy())
    assert z["mean"].dtype == np.float64 and (z["mean"] == res.mean).all() and (z["std"] == res.std).all()
    meta = json.loads(str(z["meta"][()]))
    assert meta == {"format": FORMAT, "variant": "imm", "layout": layout.as_dict(), "columns": feature_names(layout),
                    "hidden": [int(h) for h in cfg.train.hidden], "activation": cfg.train.activation,
                    "controllers": list(CONTROLLERS), "layers": len(linear)}
    # the reader gives float64, exactly the float32 values; the policy uses it as it is
    saved = read_policy(path)
    assert all(W.dtype == np.float64 and (W == z[f"W{i}"]).all() for i, (W, _) in enumerate(saved.layers))
    pol = MLPPolicy(path, layout)
    assert all((a == W).all() and (c == b).all() for (a, c), (W, b) in zip(pol._layers, saved.layers))


def test_the_same_arrays_give_the_same_bytes(trained):
    path, *_ = trained
    saved = read_policy(path)
    meta = {k: saved.meta[k] for k in ("variant", "layout", "columns", "hidden", "activation", "controllers")}
    z = _entries(path)
    layers = [(z[f"W{i}"], z[f"b{i}"]) for i in range(saved.meta["layers"])]
    assert encode_policy(meta, z["mean"], z["std"], layers) == path.read_bytes()


def test_bad_files_are_refused_naming_the_file_and_the_problem(trained, tmp_path):
    path, _, layout, _ = trained
    good = _entries(path)
    meta = json.loads(str(good["meta"][()]))

    def bad(name: str, **changes) -> str:
        entries = {**good, **changes}
        for k in [k for k, v in changes.items() if v is None]:
            del entries[k]
        (tmp_path / name).write_bytes(_npz(entries))
        return str(tmp_path / name)

    def meta_with(**kw):
        return np.array(json.dumps({**meta, **kw}))

    cases = [
        (bad("old.npz", meta=meta_with(format="lfo-policy-1")), r"old.npz: not an lfo policy file \(format 'lfo-policy-2'\)"),
        (bad("nometa.npz", meta=None), r"nometa.npz: not an lfo policy file"),
        (bad("ctrl.npz", meta=meta_with(controllers=list(CONTROLLERS[::-1]))), r"ctrl.npz: saved for controllers \["),
        (bad("short.npz", W1=None), r"short.npz: entry W1 missing"),
        (bad("shape.npz", W1=good["W1"][:, :-1]), r"shape.npz: W1 of shape .* do not follow a layer of width"),
        (bad("width.npz", mean=good["mean"][:-1]), r"width.npz: mean, std of shapes"),
        (bad("ints.npz", b0=good["b0"].astype(np.int64)), r"ints.npz: entry b0 is int64"),
        (bad("nan.npz", W0=np.full_like(good["W0"], np.nan)), r"nan.npz: entry W0 holds non-finite values"),
        (bad("pickle.npz", W0=np.array([{"a": 1}], dtype=object)),
         r"pickle.npz: entry W0: dtype object: Python objects, a pickle: refused, never unpickled"),
    ]
    for file, message in cases:
        with pytest.raises(PolicyFileError, match=message):
            read_policy(file, controllers=CONTROLLERS)
    (tmp_path / "cut.npz").write_bytes(path.read_bytes()[:200])
    with pytest.raises(PolicyFileError, match="cut.npz: cannot load policy"):
        read_policy(tmp_path / "cut.npz")
    with pytest.raises(PolicyFileError, match="absent.npz: cannot load policy"):
        read_policy(tmp_path / "absent.npz")
    other = layout._replace(features=("team",))
    with pytest.raises(PolicyFileError, match=r"policy.npz: saved for feature layout \{'features': \['team', "
                                              r"'intruders'.*but this run needs \{'features': \['team'\]"):
        MLPPolicy(path, other)


def test_a_torch_policy_file_of_the_old_format_is_refused(trained, tmp_path):
    import torch
    torch.save({"format": "lfo-policy-1", "state_dict": {}}, tmp_path / "policy.pt")
    with pytest.raises(PolicyFileError, match=r"policy.pt: not an lfo policy file \(format 'lfo-policy-2'\)"):
        MLPPolicy(tmp_path / "policy.pt")


def _zip(entries: dict[str, bytes]) -> bytes:
    """A zip of raw ``<name>.npy`` entries (deflated), as np.savez lays them out."""
    import zipfile
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in entries.items():
            zf.writestr(f"{name}.npy", data)
    return buf.getvalue()


def test_hostile_policy_files_run_nothing_and_allocate_nothing_claimed(trained, tmp_path):
    """A pickle (bare, or as an object entry, in meta or in a weight) is refused and never
    unpickled: its payload, which creates a marker file when loaded, never runs.  An entry
    whose header or zip record claims terabytes is refused before anything that size is
    allocated."""
    import struct
    from .hostile import assert_payload_is_live, npy_claiming, object_npy, peak_bytes, pickled
    path = trained[0]
    good = _entries(path)
    raw = {k: io.BytesIO() for k in good}
    for k, v in good.items():
        np.lib.format.write_array(raw[k], v, allow_pickle=False)
    raw = {k: b.getvalue() for k, b in raw.items()}
    marker = tmp_path / "payload_ran"
    huge = npy_claiming((2 ** 40, 2 ** 4), "<f4")
    lying = bytearray(_zip(raw))  # W0's central-directory record claims 4.3 GB
    cd = [i for i in range(len(lying)) if lying.startswith(b"PK\x01\x02", i)]
    w0 = next(i for i in cd if lying[i + 46:i + 46 + 6] == b"W0.npy")
    struct.pack_into("<I", lying, w0 + 24, 0xFFFFFFF0)  # uncompressed size
    cases = [
        ("bare.npz", pickled(marker), r"bare.npz: not an lfo policy file \(format 'lfo-policy-2'\): a pickle: "
                                      r"refused, never unpickled"),
        ("meta.npz", _zip({**raw, "meta": object_npy(marker)}), r"meta.npz: entry meta: dtype object: Python "
                                                                r"objects, a pickle: refused, never unpickled"),
        ("weight.npz", _zip({**raw, "W1": object_npy(marker)}), r"weight.npz: entry W1: dtype object"),
        ("huge.npz", _zip({**raw, "W0": huge}), r"huge.npz: entry W0: header claims shape \(1099511627776, 16\) "
                                                r"of float32 \(70\.4 TB\), but 16 bytes follow it"),
        ("lying.npz", bytes(lying), r"lying.npz: entry W0: header claims shape \(\d+, \d+\) of float32 "
                                    r"\(\d+\.\d kB\), but 4\.3 GB follow it"),
    ]
    for name, data, message in cases:
        (tmp_path / name).write_bytes(data)
        peak, err = peak_bytes(lambda: read_policy(tmp_path / name, controllers=CONTROLLERS))
        assert isinstance(err, PolicyFileError) and re.search(message, str(err)), (name, err)
        assert str(err).startswith(str(tmp_path / name)) and "\n" not in str(err), err
        assert peak < 4 << 20, (name, peak)
        assert not marker.exists(), name
    assert_payload_is_live(tmp_path / "live")


@pytest.mark.parametrize("entry, value, message", [
    ("std", 0.0, r"std\[3\] \(.*\) = 0\.0: not above 1e-12"),
    ("std", -1.0, r"std\[3\] \(.*\) = -1\.0: not above 1e-12"),
    ("std", 5e-324, r"std\[3\] \(.*\) = 5e-324: not above 1e-12"),
    ("std", np.nan, r"entry std holds non-finite values"),
    ("W0", np.inf, r"entry W0 holds non-finite values")])
def test_a_policy_whose_numbers_cannot_be_used_is_refused(trained, tmp_path, entry, value, message):
    """A zero std would divide every feature by zero (training writes 1 for a constant
    feature): refused in one line, not run into warnings and another policy's choices."""
    path = trained[0]
    entries = _entries(path)
    bad = entries[entry].copy()
    bad.flat[3] = value
    (tmp_path / "policy.npz").write_bytes(_npz({**entries, entry: bad}))
    with pytest.raises(PolicyFileError, match=message) as err:
        read_policy(tmp_path / "policy.npz", controllers=CONTROLLERS)
    assert str(err.value).startswith(str(tmp_path / "policy.npz")) and "\n" not in str(err.value)
