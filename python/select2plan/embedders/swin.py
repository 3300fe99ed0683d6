"""The paper's embedder: the mean of a Swin Transformer's last hidden layer, via transformers.

Select2Plan retrieves past experiences by "the average output of the last hidden layer" of a Swin
Transformer (``microsoft/swin-base-patch4-window7-224`` by default). The model comes from a local
directory (``save_pretrained`` / a downloaded snapshot) or a hub id; without hub access (the
``HF_HUB_OFFLINE=1`` environment, or no network) only a local directory or an already cached
snapshot works, and anything else fails with an error that says so.

torch and transformers are imported when an embedder is built, never at package import
(``pip install "select2plan[swin]"`` installs them).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from select2plan._deps import require
from select2plan.embedders._common import SWIN_DEFAULT_MODEL, check_images
from select2plan.errors import InputError

POOLING = "mean_last_hidden_state"

#: Image-processor settings that change the pixels the model sees (recorded, and hashed into id).
_PROCESSOR_KEYS = (
    "do_resize", "size", "resample", "do_center_crop", "crop_size", "crop_pct", "do_rescale",
    "rescale_factor", "do_normalize", "image_mean", "image_std", "do_convert_rgb",
)
_RESAMPLE_NAMES = {0: "nearest", 1: "lanczos", 2: "bilinear", 3: "bicubic", 4: "box",
                   5: "hamming"}
#: Weight files, in the order transformers prefers them; only the first format present is hashed.
_WEIGHT_PATTERNS = ("*.safetensors", "pytorch_model*.bin", "tf_model*.h5", "flax_model*.msgpack")

ProgressArg = bool | Callable[[int, int], None] | None


def _env_offline() -> bool:
    return os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in {"1", "true", "yes", "on"}


def _local_dir(model: str | Path) -> Path | None:
    """The model's directory when ``model`` names a local path; None for a hub id.

    Something that exists, or that is written like a path (absolute, ``./``, ``~``, a Path
    object), is local; a missing local path raises ``FileNotFoundError`` instead of being sent to
    the hub as an id.
    """
    text = str(model)
    path = Path(text).expanduser()
    looks_local = isinstance(model, Path) or text.startswith((".", "~", "/")) or "\\" in text
    if path.exists():
        if not path.is_dir():
            raise InputError(f"model: {text!r} is a file; pass the directory that holds "
                             f"config.json, the weights and preprocessor_config.json")
        return path.resolve()
    if looks_local:
        raise FileNotFoundError(f"model: no such model directory {text!r}")
    return None


def _hash_files(directory: Path) -> str | None:
    """sha256 over config.json and the weight files (name + content) of a model directory."""
    files: list[Path] = []
    for pattern in _WEIGHT_PATTERNS:
        files = sorted(directory.glob(pattern))
        if files:
            break
    if not files:
        return None
    h = hashlib.sha256()
    for f in [directory / "config.json", *files]:
        if not f.is_file():
            continue
        h.update(f.name.encode() + b"\0")
        with f.open("rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 22), b""):
                h.update(chunk)
    return h.hexdigest()


def _hash_state(net: Any) -> str:
    """sha256 of the loaded parameters (names, shapes, bytes): the fallback weights identity."""
    h = hashlib.sha256()
    for name, t in sorted(net.state_dict().items()):
        arr = t.detach().cpu().contiguous().float().numpy()
        h.update(f"{name}:{arr.shape}\0".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def _hub_snapshot(repo: str, revision: str | None) -> Path | None:
    """The local cache snapshot of a hub model (its directory name is the commit hash)."""
    try:
        from huggingface_hub import try_to_load_from_cache
    except ImportError:  # pragma: no cover - transformers depends on huggingface_hub
        return None
    found = try_to_load_from_cache(repo, "config.json", revision=revision)
    return Path(found).parent if isinstance(found, str) else None


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


def _processor_settings(processor: Any) -> dict[str, Any]:
    d = processor.to_dict() if hasattr(processor, "to_dict") else dict(vars(processor))
    out: dict[str, Any] = {}
    for key in _PROCESSOR_KEYS:
        if key not in d or d[key] is None:
            continue
        v = d[key]
        if isinstance(v, dict):
            v = {k: x for k, x in v.items() if x is not None}
        out[key] = _jsonable(v)
    if isinstance(out.get("resample"), int):
        out["resample_name"] = _RESAMPLE_NAMES.get(out["resample"], str(out["resample"]))
    return out


def _progress_callback(progress: ProgressArg, total: int, label: str
                       ) -> Callable[[int, int], None] | None:
    """The user's ``progress(done, total)`` callback, or a tqdm bar on stderr (True: always;
    None: above 64 images and only on a terminal; False: none)."""
    if callable(progress):
        return progress
    if progress is False or (progress is None and total <= 64):
        return None
    from select2plan._progress import tqdm_progress

    return tqdm_progress(label, disable=False if progress is True else None)


class SwinEmbedder:
    """Swin Transformer embedding (mean of ``last_hidden_state`` over tokens), float32 [B, dim].

    ``model``: a local directory (``save_pretrained`` output or a downloaded snapshot, holding the
    weights and ``preprocessor_config.json``) or a hub id. ``device``: "cpu", "cuda", ... (CUDA
    when available by default). Images go through in chunks of ``batch_size``; ``progress`` is
    a callback ``progress(done, total)``, True / False to force a stderr bar on / off, or None for
    a bar above 64 images. ``local_files_only`` (default: on when ``HF_HUB_OFFLINE`` is set)
    forbids network access; ``revision`` pins a hub revision.

    ``id`` is ``swin:<hub id or directory name>@<commit or sha256 of the weights>[:12]``, then
    the pooling and a hash of the pixel preprocessing: other weights or preprocessing, other id.
    A local model is named by its directory's name, not its path, so moving it keeps the id.
    """

    def __init__(self, model: str | Path = SWIN_DEFAULT_MODEL, *, device: str | None = None,
                 batch_size: int = 16, progress: ProgressArg = None,
                 local_files_only: bool | None = None, revision: str | None = None) -> None:
        torch = require("torch", "the Swin embedder")
        transformers = require("transformers", "the Swin embedder")
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise InputError(f"batch_size: expected an integer >= 1, got {batch_size!r}")
        if not isinstance(model, str | Path) or not str(model).strip():
            raise InputError(f"model: expected a directory or a hub id, got {model!r}")
        local = _local_dir(model)
        offline = _env_offline() if local_files_only is None else bool(local_files_only)
        source = str(local) if local is not None else str(model).strip()
        kwargs: dict[str, Any] = {"local_files_only": offline or local is not None}
        if revision is not None and local is None:
            kwargs["revision"] = revision
        try:
            processor = transformers.AutoImageProcessor.from_pretrained(source, **kwargs)
            net = transformers.AutoModel.from_pretrained(source, **kwargs)
        except Exception as e:  # transformers raises OSError, ValueError, hub errors
            if local is not None:
                raise OSError(f"model: cannot load a Swin model from directory {source!r} (it "
                              f"needs config.json, the weights and preprocessor_config.json; "
                              f"save both model and image processor with save_pretrained): "
                              f"{e}") from e
            why = ("offline mode (HF_HUB_OFFLINE=1 or local_files_only=True) and not in the "
                   "local cache" if offline else "the hub is unreachable or has no such model")
            raise OSError(
                f"model: cannot load {source!r} from the Hugging Face hub: {why}. Without hub "
                f"access, pass a local directory instead: download the model once where the hub "
                f"is reachable (model.save_pretrained(DIR) and processor.save_pretrained(DIR), or "
                f"`hf download {source} --local-dir DIR`), then use SwinEmbedder(DIR) / "
                f"get_embedder('swin:DIR'). ({type(e).__name__}: {e})"
            ) from e

        if device is None:
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self._torch = torch
        self.device = str(device)
        self._net = net.float().eval().to(self.device)
        self._processor = processor
        self.batch_size = batch_size
        self.progress = progress
        self.source = source

        config = net.config
        dim = getattr(net, "num_features", None) or getattr(config, "hidden_size", None)
        if dim is None:  # pragma: no cover - every Swin config has hidden_size
            raise InputError(f"model: {source!r}: cannot tell the embedding size from its config")
        self.dim = int(dim)

        if local is not None:
            self.model_name = local.name
            weights = _hash_files(local)
            self.revision = weights[:12] if weights else _hash_state(net)[:12]
        else:
            self.model_name = source
            snapshot = _hub_snapshot(source, revision)
            if snapshot is not None and len(snapshot.name) >= 12:
                self.revision = snapshot.name[:12]
            else:
                self.revision = _hash_state(net)[:12]

        settings = _processor_settings(processor)
        self.preprocessing: dict[str, Any] = {
            "kind": "swin",
            "processor": type(processor).__name__,
            **settings,
            "colour_order": "RGB (input BGR converted)",
            "pooling": POOLING,
            "model_type": getattr(config, "model_type", None),
        }
        pp_hash = hashlib.sha256(
            json.dumps({**settings, "pooling": POOLING}, sort_keys=True).encode()).hexdigest()
        self.id = f"swin:{self.model_name}@{self.revision}:{POOLING}:pp{pp_hash[:8]}"

    def __repr__(self) -> str:
        return f"SwinEmbedder(id={self.id!r}, dim={self.dim}, device={self.device!r})"

    def pixel_values(self, images: Sequence[np.ndarray]) -> Any:
        """The processor's tensor [B, 3, h, w] for BGR/gray uint8 images (converted to RGB)."""
        rgb = [np.ascontiguousarray(img[:, :, ::-1]) for img in check_images(images)]
        return self._processor(images=rgb, return_tensors="pt",
                               input_data_format="channels_last")["pixel_values"]

    def embed(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Embed a batch of BGR/gray uint8 images -> C-contiguous float32 [B, dim]."""
        checked = check_images(images)
        out = np.empty((len(checked), self.dim), dtype=np.float32)
        if not checked:
            return out
        bar = _progress_callback(self.progress, len(checked), "swin")
        torch = self._torch
        with torch.inference_mode():
            for start in range(0, len(checked), self.batch_size):
                chunk = checked[start:start + self.batch_size]
                pixels = self.pixel_values(chunk).to(self.device, dtype=torch.float32)
                hidden = self._net(pixel_values=pixels).last_hidden_state
                out[start:start + len(chunk)] = hidden.mean(dim=1).float().cpu().numpy()
                if bar is not None:
                    bar(start + len(chunk), len(checked))
        return out
