"""`pipeline export [--model M] --out model.onnx [--force]`: the camera net as ONNX, for
`pipeline score --runtime onnx`, which then needs onnxruntime and numpy but not torch.

The network (a StepNet, or an Ensemble's mean-probability forward) is exported with a
dynamic time axis; its card goes beside it as ``<name>.card.json`` (layout.onnx_card_path):
the checkpoint's card, normaliser and classes, the net's receptive radius, the checkpoint's
and the ONNX file's sha256 and the opset. Both files are written atomically, and only after
onnxruntime reproduces torch's outputs on random inputs within ``TOLERANCE``. ``open_onnx``
is the other side: the model ``score --runtime onnx`` runs. Torch is imported only to export.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from models import onnx_runtime
from pipeline import layout
from pipeline.io import InputError, atomic_path, file_sha256

EXTRA = "needs the [onnx] extra: pip install 'roadvib[onnx]'"
TOLERANCE = 1e-4  # largest |onnxruntime - torch| allowed on any output (probability, cm, log m/km)
OPSET = 20  # the ONNX default-domain opset of the export (onnxruntime >= 1.18 runs it)
CHECK_STEPS = (1, 150, 3000)  # sequence lengths (steps) of the self-check: shorter and longer than the radius


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export the camera model as ONNX for `score --runtime onnx`")
    p.add_argument("--model", type=Path, help="model folder from `pipeline train`, or its model.pt "
                   "(default: the bundled model)")
    p.add_argument("--out", required=True, type=Path,
                   help="the .onnx file to write; its card goes beside it as NAME.card.json")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    res = export_onnx(args.model, args.out, args.force)
    if not getattr(args, "quiet", False):
        print(f"wrote {res['out']} (opset {res['opset']}, {res['bytes'] / 1e3:.0f} kB) and {res['card']}; "
              f"onnxruntime matches torch within {res['max_abs_error']:.1e}")
    return 0


def require(modules: tuple[str, ...], who: str) -> None:
    """Import ``modules``, or one InputError line naming the [onnx] extra."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:
            raise InputError(f"{who}: {EXTRA}") from None


def checkpoint_path(model: Path | None) -> Path:
    """The torch checkpoint of ``--model``: a model folder's model.pt, a .pt file, or the bundled one."""
    model = layout.BUNDLED_MODEL_DIR if model is None else Path(model)
    path = layout.MODEL.at(model) if model.is_dir() else model
    if not path.is_file():
        raise InputError(f"--model {model}: no such model folder or checkpoint file")
    return path


def check_out(out: Path, force: bool) -> tuple[Path, Path]:
    """(ONNX path, card path) of ``--out``, refused if it is not a .onnx name or exists without ``force``."""
    out = Path(out)
    if out.suffix != ".onnx":
        raise InputError(f"--out {out}: name the file NAME.onnx (its card goes beside it as NAME.card.json)")
    if out.is_dir():
        raise InputError(f"--out {out}: is a folder; name the .onnx file to write")
    card = layout.onnx_card_path(out)
    if not force:
        for p in (out, card):
            if p.exists():
                raise InputError(f"--out {out}: {p} exists; pass --force to replace it")
    return out, card


def export_onnx(model: Path | None, out: Path, force: bool = False) -> dict:
    """Export the camera model of ``model`` (None: the bundled one) to ``out`` and its card
    beside it; return the paths, the opset, the size and the self-check's largest error."""
    require(("onnx", "onnxscript", "onnxruntime"), "pipeline export")
    from pipeline.scoring import camera_card, load_checkpoint

    path = checkpoint_path(model)
    out, card_path = check_out(out, force)
    net, norm, payload = load_checkpoint(path)
    camera_card(payload, norm, path)
    data, opset = to_onnx(net, len(norm.channels))
    meta = {"schema": onnx_runtime.CARD_SCHEMA, "card": payload["card"], "normaliser": norm.to_dict(),
            "classes": list(payload["classes"]), "radius": int(net.radius), "n_members": payload["n_members"],
            "net": payload["net"], "checkpoint_sha256": file_sha256(path), "opset": opset,
            "onnx_sha256": onnx_runtime.sha256_bytes(data), "exported_by": layout.package_version()}
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp_onnx, atomic_path(card_path) as tmp_card:
        tmp_onnx.write_bytes(data)
        tmp_card.write_text(json.dumps(meta, indent=2))
        ort_net, _ = onnx_runtime.load(tmp_onnx, tmp_card)
        err = max_error(net, norm, ort_net)
        if not err <= TOLERANCE:  # NaN fails too
            raise InputError(f"--out {out}: onnxruntime's outputs differ from torch's by up to {err:.3g} "
                             f"(more than {TOLERANCE:g}); nothing written")
    return {"out": out, "card": card_path, "opset": opset, "bytes": len(data), "max_abs_error": err}


def to_onnx(net, n_inputs: int) -> tuple[bytes, int]:
    """(the serialised ONNX model, its default-domain opset) of ``net``: x (1, C, steps) ->
    probs (1, K, steps), severity_cm (1, steps), log_iri (1, steps), steps dynamic."""
    import torch

    class Probabilities(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, x):
            logits, severity, log_iri = self.net(x)
            return torch.softmax(logits, dim=1), severity, log_iri

    wrapper = Probabilities(net).eval()
    x = torch.zeros(1, n_inputs, 2 * net.radius + 17)
    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # it warns of optional torchvision operators this net does not use
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(wrapper, (x,), None, dynamo=True, input_names=[onnx_runtime.INPUT],
                                        output_names=list(onnx_runtime.OUTPUTS), external_data=False,
                                        dynamic_shapes={"x": {2: torch.export.Dim("steps", min=1)}},
                                        opset_version=OPSET, verbose=False)
    except Exception as exc:  # the exporter raises many types, with pages of advice
        text = str(exc).strip()
        why = text.splitlines()[0][:200] if text else type(exc).__name__
        raise InputError(f"pipeline export: torch {torch.__version__} cannot export the net ({why}); it needs "
                         "torch >= 2.6 and the [onnx] extra") from None
    finally:
        quiet.setLevel(level)
    proto = program.model_proto
    opset = next(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx"))
    return proto.SerializeToString(), int(opset)


def max_error(net, norm, ort_net: onnx_runtime.OnnxStepNet, seed: int = 0) -> float:
    """The largest |onnxruntime - torch| over the raw outputs on random inputs of CHECK_STEPS
    lengths, and over the whole prediction (normaliser included) of a random step table."""
    import torch

    from models.train import predict_steps

    rng = np.random.default_rng(seed)
    worst = 0.0
    with torch.no_grad():
        for n in CHECK_STEPS:
            x = rng.standard_normal((len(norm.channels), n)).astype(np.float32)
            logits, sev, log_iri = net(torch.from_numpy(x)[None])
            want = (torch.softmax(logits, dim=1)[0].numpy(), sev[0].numpy(), log_iri[0].numpy())
            worst = max(worst, *(float(np.max(np.abs(g - w))) for g, w in zip(ort_net.run(x), want, strict=True)))
    n = CHECK_STEPS[-1]
    df = pd.DataFrame({c: rng.lognormal(0.0, 2.0, n) * rng.choice([-1, 1], n) for c in norm.channels})
    df.iloc[rng.integers(0, n, n // 20), 0] = np.nan
    df.insert(0, "t", np.arange(n) * (norm.dt_s or 0.05))
    got, want = ort_net.predict(df, chunk=n // 3), predict_steps(net, norm, df)
    for field in ("probs", "severity_cm", "iri_m_km"):
        g, w = getattr(got, field), getattr(want, field)
        scale = np.maximum(np.abs(w), 1.0) if field == "iri_m_km" else 1.0  # IRI relative above 1 m/km
        worst = max(worst, float(np.max(np.abs(g - w) / scale)))
    return worst


def open_onnx(model: Path | None) -> tuple[onnx_runtime.OnnxStepNet, dict, Path]:
    """(net, card JSON, ONNX path) for ``score --runtime onnx``: ``model`` is the .onnx file or
    a folder holding model.onnx (None: the bundled one). One InputError line if it is missing,
    unreadable, its card does not match it, or a model.pt beside it is not the one it was
    exported from (a stale export). Needs onnxruntime, not torch."""
    require(("onnxruntime",), "score --runtime onnx")
    if model is None:
        path = layout.ONNX_MODEL.at(layout.BUNDLED_MODEL_DIR)
        if not path.is_file():
            raise InputError(f"{path}: this install has no bundled ONNX model; build it with `pipeline export "
                             f"--model {layout.BUNDLED_MODEL_DIR} --out {path}` or pass --model")
    else:
        path = layout.ONNX_MODEL.at(model) if Path(model).is_dir() else Path(model)
        if not path.is_file():
            raise InputError(f"--model {model}: no such ONNX model; make one with `pipeline export --model "
                             f"{path.parent} --out {path}`")
    try:
        net, meta = onnx_runtime.load(path, layout.onnx_card_path(path))
    except onnx_runtime.OnnxModelError as exc:
        raise InputError(str(exc)) from None
    source = layout.MODEL.at(path.parent)
    if source.is_file() and file_sha256(source) != meta.get("checkpoint_sha256"):
        raise InputError(f"{path}: exported from another checkpoint than {source} beside it (stale); re-export "
                         f"with `pipeline export --model {path.parent} --out {path} --force`")
    return net, meta, path
