"""Embedders: the Protocol, the registry, the classical offline fallback and Swin.

Swin is tested for real with tiny randomly initialised weights saved to a temp dir and loaded
through the same path as a user's local model (``get_embedder("swin:<dir>")``); no network.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap

os.environ["HF_HUB_OFFLINE"] = "1"  # before anything imports huggingface_hub
os.environ["TRANSFORMERS_OFFLINE"] = "1"

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from select2plan.embedders import (  # noqa: E402
    ClassicalEmbedder,
    Embedder,
    available_embedders,
    check_images,
    get_embedder,
)

TINY_SWIN = dict(image_size=32, patch_size=2, embed_dim=16, depths=[1, 2, 1], num_heads=[2, 2, 4],
                 window_size=2)
TINY_DIM = 16 * 2 ** 2  # embed_dim * 2 ** (num_layers - 1)


# --------------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="module")
def frames(synthetic_frames) -> dict[str, list[np.ndarray]]:
    """Two synthetic rooms, two frames each (640x480 BGR; the session's frames 0-1 of each)."""
    out: dict[str, list[np.ndarray]] = {}
    for f in [*synthetic_frames[:2], *synthetic_frames[4:6]]:
        out.setdefault(f.room, []).append(f.image.copy())  # writable, as a user's image is
    assert len(out) == 2 and all(len(v) == 2 for v in out.values())
    return out


def _save_tiny_swin(directory, seed: int, size: int = 32) -> None:
    import torch
    from transformers import SwinConfig, SwinModel, ViTImageProcessor

    torch.manual_seed(seed)
    SwinModel(SwinConfig(**TINY_SWIN)).save_pretrained(directory)
    ViTImageProcessor(size={"height": size, "width": size}).save_pretrained(directory)


@pytest.fixture(scope="module")
def swin_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("models") / "tiny-swin"
    _save_tiny_swin(d, seed=0)
    return d


@pytest.fixture(scope="module")
def swin(swin_dir):
    return get_embedder(f"swin:{swin_dir}", device="cpu")


def _direct(model_dir, rgb_images: list[np.ndarray]) -> np.ndarray:
    """The paper's embedding by hand: processor -> SwinModel -> mean of the last hidden layer."""
    import torch
    from transformers import AutoImageProcessor, SwinModel

    processor = AutoImageProcessor.from_pretrained(model_dir)
    model = SwinModel.from_pretrained(model_dir).eval()
    pixels = processor(images=rgb_images, return_tensors="pt")["pixel_values"]
    with torch.no_grad():
        return model(pixel_values=pixels).last_hidden_state.mean(1).numpy()


def _rgb(bgr: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _some_images(frames) -> list[np.ndarray]:
    """Varied sizes and kinds: full frames, a crop, a small colourful image."""
    a, b = frames.values()
    rng = np.random.default_rng(1)
    return [a[0], b[0], a[1][100:300, 50:400], rng.integers(0, 256, (40, 60, 3), dtype=np.uint8),
            b[1], cv2.resize(a[0], (320, 240))]


# --------------------------------------------------------------------------------------------
# registry and laziness


def test_registry_names_and_errors():
    assert available_embedders() == ["classical", "swin"]
    e = get_embedder("classical", grid=2)
    assert isinstance(e, ClassicalEmbedder) and isinstance(e, Embedder)
    assert e.dim == (1 + 4) * (8 + 4 + 4 + 9) + 1
    with pytest.raises(ValueError, match=r"unknown embedder 'clip'.*classical, swin"):
        get_embedder("clip")
    with pytest.raises(ValueError, match="spec"):
        get_embedder("")
    with pytest.raises(ValueError, match="classical"):
        get_embedder("classical:x")
    with pytest.raises(ValueError, match="swin:"):
        get_embedder("swin:")


def _run(code: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, env={**os.environ, "HF_HUB_OFFLINE": "1", **(env or {})})


def test_import_is_light_and_classical_needs_no_torch():
    r = _run("""
        import sys
        import select2plan.embedders as E
        heavy = [m for m in ("torch", "transformers", "cv2") if m in sys.modules]
        assert not heavy, heavy
        e = E.get_embedder("classical")
        assert "torch" not in sys.modules and "transformers" not in sys.modules
        print(e.embed([__import__("numpy").zeros((8, 8, 3), "uint8")]).shape)
    """)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "(1, 426)"


def test_missing_transformers_gives_install_hint():
    r = _run("""
        import sys
        sys.modules["transformers"] = None  # as if not installed
        from select2plan.embedders import get_embedder
        from select2plan.errors import MissingDependencyError
        try:
            get_embedder("swin:/nonexistent")
        except MissingDependencyError as e:
            assert isinstance(e, ImportError) and e.extra == "swin", (type(e), e.extra)
            print(e)
        else:
            raise SystemExit("no MissingDependencyError")
    """)
    assert r.returncode == 0, r.stderr
    assert 'pip install "select2plan[swin]"' in r.stdout and "transformers" in r.stdout
    assert "--embedder classical" in r.stdout  # the offline alternative


def test_embedder_errors_are_input_errors():
    from select2plan.embedders import ClassicalEmbedder
    from select2plan.errors import InputError

    for call, match in [(lambda: get_embedder("nope"), "^spec: unknown embedder"),
                        (lambda: get_embedder("classical:x"), "takes no ':' argument"),
                        (lambda: ClassicalEmbedder(grid=0), "^grid:"),
                        (lambda: check_images([np.zeros((4, 4), np.float32)]), "dtype uint8")]:
        with pytest.raises(InputError, match=match):
            call()


# --------------------------------------------------------------------------------------------
# input checking


def test_check_images_converts_gray_and_keeps_bgr():
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4)
    bgr = np.zeros((3, 4, 3), np.uint8)
    bgr[..., 0] = 255
    out = check_images([gray, gray[:, :, None], bgr[:, ::-1]])
    assert [o.shape for o in out] == [(3, 4, 3)] * 3
    assert np.array_equal(out[0], cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR))
    assert np.array_equal(out[1], out[0])
    assert out[2].flags["C_CONTIGUOUS"] and np.array_equal(out[2], bgr)
    assert check_images([]) == []
    assert len(check_images(np.zeros((2, 5, 5, 3), np.uint8))) == 2


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.zeros((8, 8, 3), np.float32), r"images\[2\].*uint8"),
        (np.zeros((8, 8, 4), np.uint8), r"images\[2\].*HxWx3.*BGRA"),
        (np.zeros((0, 8, 3), np.uint8), r"images\[2\].*empty"),
        (np.zeros((8, 8, 3, 1), np.uint8), r"images\[2\].*shape"),
        (np.zeros(8, np.uint8), r"images\[2\].*shape"),
        ([[1, 2], [3, 4]], r"images\[2\].*numpy array"),
    ],
)
def test_bad_images_name_their_index(bad, match):
    good = np.zeros((8, 8, 3), np.uint8)
    e = ClassicalEmbedder()
    with pytest.raises(ValueError, match=match):
        e.embed([good, good, bad])
    with pytest.raises(ValueError, match=match):
        check_images([good, good, bad])


def test_a_single_image_must_be_wrapped_in_a_list():
    with pytest.raises(ValueError, match="wrap a single image in a list"):
        ClassicalEmbedder().embed(np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(ValueError, match="sequence"):
        ClassicalEmbedder().embed("frame.png")


# --------------------------------------------------------------------------------------------
# classical offline fallback


def test_classical_is_named_as_the_offline_fallback():
    e = ClassicalEmbedder()
    assert "offline-fallback" in e.id and e.id.startswith("classical-offline-fallback-v1:grid4")
    assert "not Swin" in (ClassicalEmbedder.__doc__ or "")
    assert "offline fallback" in (ClassicalEmbedder.__doc__ or "").lower()
    assert e.dim == 17 * 25 + 1 == 426
    assert json.loads(json.dumps(e.preprocessing)) == e.preprocessing
    assert e.preprocessing["colour_order"] == "BGR"
    assert ClassicalEmbedder(grid=3).id != e.id and ClassicalEmbedder(size=(64, 48)).id != e.id
    with pytest.raises(ValueError, match="grid"):
        ClassicalEmbedder(grid=0)


def test_classical_shape_norm_and_determinism(frames):
    imgs = _some_images(frames)
    e = ClassicalEmbedder()
    v = e.embed(imgs)
    assert v.shape == (len(imgs), e.dim) and v.dtype == np.float32 and v.flags["C_CONTIGUOUS"]
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)
    assert np.array_equal(v, ClassicalEmbedder().embed(imgs))
    assert np.array_equal(v[2:3], e.embed([imgs[2]]))  # batching changes nothing
    assert (v >= 0).all()
    empty = e.embed([])
    assert empty.shape == (0, e.dim) and empty.dtype == np.float32


def test_classical_constant_images_are_finite_and_nonzero():
    e = ClassicalEmbedder()
    imgs = [np.zeros((480, 640, 3), np.uint8), np.full((480, 640, 3), 255, np.uint8),
            np.full((30, 20), 128, np.uint8), np.zeros((1, 1, 3), np.uint8),
            np.full((10, 10, 3), (0, 0, 255), np.uint8)]
    v = e.embed(imgs)
    assert np.isfinite(v).all()
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)
    # the gradient blocks (last 17 * 9 components before the bias) are exactly zero
    assert not v[:, -1 - 17 * 9:-1].any()
    sims = v @ v.T
    assert np.isfinite(sims).all()
    assert sims[0, 3] > 0.9999  # black is black at any size
    assert (sims[0, [1, 2, 4]] < 0.9).all() and sims[1, 4] < 0.9  # and differs from the others


@settings(max_examples=30, deadline=None)
@given(h=st.integers(1, 40), w=st.integers(1, 40), seed=st.integers(0, 2**32 - 1),
       gray=st.booleans())
def test_classical_any_image_gives_a_unit_vector(h, w, seed, gray):
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (h, w) if gray else (h, w, 3), dtype=np.uint8)
    v = ClassicalEmbedder().embed([img])
    assert np.isfinite(v).all() and abs(float(np.linalg.norm(v)) - 1.0) < 1e-5


def test_classical_grayscale_equals_replicated_bgr():
    rng = np.random.default_rng(3)
    gray = cv2.GaussianBlur(rng.integers(0, 256, (120, 160), dtype=np.uint8), (9, 9), 3)
    e = ClassicalEmbedder()
    v = e.embed([gray, gray[:, :, None], cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)])
    assert np.array_equal(v[0], v[2]) and np.array_equal(v[1], v[2])


def test_classical_similar_images_are_closer_than_other_rooms(frames):
    (a0, a1), (b0, b1) = frames.values()
    rng = np.random.default_rng(7)
    noisy = np.clip(a0 + rng.normal(0, 6, a0.shape), 0, 255).astype(np.uint8)
    shifted = cv2.warpAffine(a0, np.float32([[1, 0, 12], [0, 1, -8]]), (640, 480),
                             borderMode=cv2.BORDER_REPLICATE)
    e = ClassicalEmbedder()
    v = e.embed([a0, noisy, shifted, a1, b0, b1])
    sim = v @ v[0]
    other_room = max(sim[4], sim[5])
    assert sim[1] > other_room and sim[2] > other_room and sim[3] > other_room, sim
    assert (v[4] @ v[5]) > max(v[4] @ v[1], v[4] @ v[3])  # and symmetric for the other room
    # a flipped colour order is a different picture to a colour descriptor
    assert float(e.embed([a0[:, :, ::-1]])[0] @ v[0]) < 0.99


# --------------------------------------------------------------------------------------------
# Swin (tiny random weights, loaded like a user's local model)


def test_swin_loads_from_a_local_dir_with_shape_dtype_and_metadata(swin, swin_dir, frames):
    from select2plan.embedders import SwinEmbedder

    assert isinstance(swin, SwinEmbedder) and isinstance(swin, Embedder)
    assert swin.dim == TINY_DIM and swin.device == "cpu"
    imgs = _some_images(frames) + [cv2.cvtColor(frames["synth0-room00"][0], cv2.COLOR_BGR2GRAY)]
    v = swin.embed(imgs)
    assert v.shape == (len(imgs), TINY_DIM) and v.dtype == np.float32 and v.flags["C_CONTIGUOUS"]
    assert np.isfinite(v).all()
    assert swin.embed([]).shape == (0, TINY_DIM)
    assert swin.id.startswith("swin:tiny-swin@") and "mean_last_hidden_state" in swin.id
    pp = swin.preprocessing
    assert json.loads(json.dumps(pp)) == pp
    assert pp["pooling"] == "mean_last_hidden_state" and pp["size"] == {"height": 32, "width": 32}
    assert pp["image_mean"] == [0.5, 0.5, 0.5] and "RGB" in pp["colour_order"]
    with pytest.raises(ValueError, match=r"images\[1\].*uint8"):
        swin.embed([imgs[0], imgs[0].astype(np.float32)])


def test_swin_equals_the_direct_forward_on_the_rgb_image(swin, swin_dir, frames):
    imgs = _some_images(frames)
    got = swin.embed(imgs)
    np.testing.assert_allclose(got, _direct(swin_dir, [_rgb(i) for i in imgs]), atol=1e-5)
    assert np.array_equal(got, swin.embed(imgs))  # deterministic


def test_swin_converts_bgr_to_rgb(swin, swin_dir, frames):
    bgr = frames["synth0-room00"][0]
    flipped = np.ascontiguousarray(bgr[:, :, ::-1])
    v = swin.embed([bgr, flipped])
    assert np.abs(v[0] - v[1]).max() > 1e-3  # colour order matters to the model
    # the flipped copy, read as BGR, is the original read as RGB: it equals the direct run on it
    np.testing.assert_allclose(v[1], _direct(swin_dir, [bgr])[0], atol=1e-5)
    np.testing.assert_allclose(v[0], _direct(swin_dir, [_rgb(bgr)])[0], atol=1e-5)


def test_swin_batching_and_progress(swin_dir, frames, capsys):
    imgs = _some_images(frames)
    calls: list[tuple[int, int]] = []
    one = get_embedder(f"swin:{swin_dir}", batch_size=1, device="cpu").embed(imgs)
    four_e = get_embedder(f"swin:{swin_dir}", batch_size=4, device="cpu",
                          progress=lambda d, t: calls.append((d, t)))
    four = four_e.embed(imgs)
    np.testing.assert_allclose(one, four, atol=1e-5)
    assert calls == [(4, 6), (6, 6)]
    capsys.readouterr()
    get_embedder(f"swin:{swin_dir}", progress=True).embed(imgs[:2])
    err = capsys.readouterr().err  # a tqdm bar
    assert "swin" in err and "2/2" in err
    get_embedder(f"swin:{swin_dir}").embed(imgs[:3])  # a small batch: no bar
    assert "swin" not in capsys.readouterr().err
    with pytest.raises(ValueError, match="batch_size"):
        get_embedder(f"swin:{swin_dir}", batch_size=0)


def test_swin_id_follows_the_weights_and_preprocessing(swin, swin_dir, tmp_path, frames):
    again = get_embedder(f"swin:{swin_dir}")
    assert again.id == swin.id
    moved = tmp_path / "elsewhere" / "tiny-swin"
    shutil.copytree(swin_dir, moved)
    assert get_embedder(f"swin:{moved}").id == swin.id  # identity is content, not location

    other = tmp_path / "b" / "tiny-swin"
    _save_tiny_swin(other, seed=1)
    e2 = get_embedder(f"swin:{other}")
    assert e2.id != swin.id and e2.dim == swin.dim
    img = frames["synth0-room00"][0]
    assert np.abs(e2.embed([img]) - swin.embed([img])).max() > 1e-3

    resized = tmp_path / "c" / "tiny-swin"
    shutil.copytree(swin_dir, resized)
    from transformers import ViTImageProcessor

    ViTImageProcessor(size={"height": 64, "width": 64}).save_pretrained(resized)
    e3 = get_embedder(f"swin:{resized}")
    assert e3.id != swin.id and e3.preprocessing["size"] == {"height": 64, "width": 64}


def test_swin_offline_hub_id_and_bad_paths_fail_clearly(tmp_path):
    assert os.environ["HF_HUB_OFFLINE"] == "1"
    with pytest.raises(OSError, match=r"(?s)offline.*pass a local directory"):
        get_embedder("swin:select2plan-tests/no-such-swin")
    with pytest.raises(OSError, match="pass a local directory"):
        get_embedder("swin:select2plan-tests/no-such-swin", local_files_only=True)
    with pytest.raises(FileNotFoundError, match="no such model directory"):
        get_embedder(f"swin:{tmp_path / 'missing'}")
    with pytest.raises(OSError, match=r"cannot load a Swin model from directory"):
        get_embedder(f"swin:{tmp_path}")
    (tmp_path / "weights.bin").write_bytes(b"x")
    with pytest.raises(ValueError, match="is a file"):
        get_embedder(f"swin:{tmp_path / 'weights.bin'}")


def test_swin_on_cuda_matches_cpu_when_available(swin, swin_dir, frames):
    import torch

    imgs = _some_images(frames)[:2]
    if not torch.cuda.is_available():  # CPU-only CI: the default device is the CPU
        assert get_embedder(f"swin:{swin_dir}").device == "cpu"
        return
    gpu = get_embedder(f"swin:{swin_dir}", device="cuda")
    np.testing.assert_allclose(gpu.embed(imgs), swin.embed(imgs), atol=1e-4)


def test_swin_hub_id_from_the_offline_cache_uses_the_commit(swin, swin_dir, tmp_path):
    """A hub id already in the local cache loads offline; its id names the cached commit."""
    commit = "0123456789abcdef0123456789abcdef01234567"
    repo = tmp_path / "hub" / "models--select2plan-tests--tiny-swin"
    shutil.copytree(swin_dir, repo / "snapshots" / commit)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    r = _run("""
        import numpy as np
        from select2plan.embedders import get_embedder
        e = get_embedder("swin:select2plan-tests/tiny-swin", device="cpu")
        print(e.id)
        print(e.embed([np.full((40, 50, 3), 90, np.uint8)]).tolist())
    """, env={"HF_HUB_CACHE": str(tmp_path / "hub")})
    assert r.returncode == 0, r.stderr[-3000:]
    got_id, vec = r.stdout.strip().splitlines()[-2:]
    assert got_id.startswith(f"swin:select2plan-tests/tiny-swin@{commit[:12]}:")
    assert got_id.split(":", 2)[2] == swin.id.split(":", 2)[2]  # same pooling and preprocessing
    np.testing.assert_allclose(json.loads(vec), swin.embed([np.full((40, 50, 3), 90, np.uint8)]),
                               atol=1e-5)
