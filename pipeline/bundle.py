"""`pipeline bundle [--config train.toml] [--work runs/bundle]`: build the default model.

One command from nothing to the model `score` and `evaluate` use without --model: the
recipe's [data] table says which varied dataset to simulate, its [train] table how to
train. It runs generate -> features -> train in ``--work`` (each step resumes, so a rerun
after a kill picks up where it stopped), then installs the camera model, its IMU
reference and their metrics into the package (``layout.BUNDLED_MODEL_DIR``), with a
human-readable card, ``CARD.md``, beside them. `bench/bench_shift.py` adds its per-shift
figures to that card, `bench/bench_detectability.py` its figures by crossing speed
(``write_card``).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

from features.extract import DEFAULT_METHOD, METHODS
from models.train import TrainConfig
from pipeline import layout
from pipeline.config import ConfigError, from_dict, read_toml, to_dict
from pipeline.io import InputError, atomic_write_bytes, atomic_write_text, file_sha256
from pipeline.outputs import ResultSet

#: The shipped recipe (package data), the default of --config.
DEFAULT_RECIPE = Path(__file__).resolve().parent / "configs" / "train.toml"
INSTALLED = (layout.MODEL, layout.IMU_MODEL, layout.METRICS)


@dataclass(frozen=True)
class DataRecipe:
    """The varied dataset the default model learns from: `pipeline generate` with the
    default scenario (pipeline/configs/scenario.toml), or ``scenario`` if given."""

    drives: int = field(default=400, metadata={"range": (3, 100000)})
    seed: int = field(default=2027, metadata={"range": (0, 2**31 - 1)})
    duration_s: float = field(default=20.0, metadata={"range": (6.0, 3600.0)})
    scenario: str = ""  # path of a scenario TOML; "" is the default scenario
    method: str = DEFAULT_METHOD


@dataclass(frozen=True)
class Recipe:
    data: DataRecipe = DataRecipe()
    train: TrainConfig = TrainConfig()


def load_recipe(path: Path | None) -> Recipe:
    """The recipe of a TOML file with [data] and [train] tables (a missing field keeps its
    default)."""
    raw = read_toml(path) if path is not None else {}
    for key in raw:
        if key not in ("data", "train"):
            raise ConfigError(f"{key}: unknown table; allowed: data, train")
    recipe = from_dict(Recipe, raw)
    if recipe.data.method not in METHODS:
        raise ConfigError(f"data.method: unknown method {recipe.data.method!r}; allowed: {', '.join(METHODS)}")
    if recipe.train.kernel % 2 == 0:
        raise ConfigError(f"train.kernel: {recipe.train.kernel} must be odd (a centred conv)")
    if recipe.data.scenario and path is not None:  # a relative scenario is beside the recipe
        scenario = Path(path).parent / recipe.data.scenario
        recipe = dataclasses.replace(recipe, data=dataclasses.replace(recipe.data, scenario=str(scenario)))
    return recipe


def recipe_record(recipe: Recipe) -> dict:
    """What the card says of the recipe: its fields and a hash of them (and of the scenario
    file's text, when one is named)."""
    plain = to_dict(recipe)
    scenario = Path(recipe.data.scenario).read_text() if recipe.data.scenario else ""
    digest = hashlib.sha256((json.dumps(plain, sort_keys=True) + scenario).encode()).hexdigest()[:16]
    return {"recipe": plain, "recipe_hash": digest}


def build(work: Path, recipe: Recipe, workers: int, install_to: Path = layout.BUNDLED_MODEL_DIR,
          quiet: bool = False) -> dict:
    """Generate, featurise and train into ``work``; install the model into ``install_to``.
    Both folders and the scenario are checked first, before hours of work."""
    from pipeline.cli import run_verb
    from pipeline.train import train_stage

    if recipe.data.scenario and not Path(recipe.data.scenario).is_file():
        raise ConfigError(f"data.scenario: {recipe.data.scenario}: no such file")
    check_writable(Path(install_to), "--install-to")
    check_writable(Path(work), "--work")
    work = Path(work)
    data, model = work / "data", work / "model"
    d = recipe.data
    w = ["--workers", str(workers)]
    scenario = ["--config", d.scenario] if d.scenario else []
    steps = [(f"[1/3] generate: {d.drives} drives of {d.duration_s:g} s into {data}",
              ["generate", "--out", str(data), "--drives", str(d.drives), "--seed", str(d.seed),
               "--duration", str(d.duration_s), *scenario, *w]),
             (f"[2/3] features ({d.method})", ["features", "--data", str(data), "--method", d.method, *w])]
    for title, argv in steps:
        if not quiet:
            print(title)
        run_verb(argv, quiet)
    if not quiet:
        print(f"[3/3] train: camera model and IMU reference into {model}")
    # --work/model is bundle's own: a changed recipe retrains it in place.
    metrics = train_stage(data, model, d.method, recipe.train, progress=not quiet, recipe=recipe_record(recipe),
                          force=True)
    install(model, install_to)
    return metrics


def check_writable(folder: Path, what: str) -> None:
    """``folder`` exists (made if missing) and can be written, or one InputError line."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{what}: {folder}: {exc.strerror or exc}") from None
    if not os.access(folder, os.W_OK):
        raise InputError(f"{what}: {folder}: not writable")


def install(model_dir: Path, install_to: Path) -> None:
    """Copy a trained model folder's model, IMU reference and metrics into ``install_to``
    as one result set (a kill leaves the old set or the new one, never a mix) and write
    its CARD.md."""
    missing = [a.at(model_dir) for a in INSTALLED if not a.at(model_dir).is_file()]
    if missing:
        raise InputError(f"{missing[0]}: missing; train the model first")
    names = [Path(a.path).name for a in INSTALLED]
    with ResultSet(install_to, names, file_sha256(layout.MODEL.at(model_dir)), force=True, what="--install-to") as rs:
        if not rs.complete:
            for a in INSTALLED:
                atomic_write_bytes(rs.path(Path(a.path).name), a.at(model_dir).read_bytes())
    write_card(install_to)
    export_bundled(install_to)


def export_bundled(install_to: Path) -> None:
    """The installed model's ONNX export beside it (score --runtime onnx), so it never goes
    stale; without the [onnx] extra the old export is removed, and a warning says so."""
    from pipeline.export import export_onnx

    onnx = layout.ONNX_MODEL.at(install_to)
    try:
        export_onnx(install_to, onnx, force=True)
    except InputError as exc:
        for stale in (onnx, layout.onnx_card_path(onnx)):
            stale.unlink(missing_ok=True)
        print(f"warning: no ONNX export of the installed model ({exc})", file=sys.stderr)


def matching_result(path: Path, sha256: str) -> dict | None:
    """A bench's JSON at ``path`` if it exists and judged the model file of ``sha256``."""
    try:
        result = json.loads(Path(path).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    return result if isinstance(result, dict) and result.get("model_sha256") == sha256 else None


def write_card(model_dir: Path, shift: dict | None = None, found: dict | None = None) -> Path:
    """CARD.md of an installed model: its training data (recipe and hash), its figures on
    held-out drives of its own distribution, per shift (``shift``: bench_shift's JSON), by
    crossing speed (``found``: bench_detectability's JSON, used only from the test split of the
    model's own training dataset; each used only if it judged this very model file) and its
    known limits."""
    metrics = json.loads(layout.METRICS.at(model_dir).read_text())
    from models import checkpoint

    _, _, payload = checkpoint.load(layout.MODEL.at(model_dir))
    card = payload["card"]
    sha = file_sha256(layout.MODEL.at(model_dir))
    td = card["training_data"]
    recipe = json.loads(td["config"])
    split_counts = " / ".join(f"{n} {s}" for s, n in metrics["drives"].items())
    lines = [f"# roadvib default model ({card['roadvib_version']})", "",
             f"model.pt sha256 `{sha[:16]}`; camera detector of {', '.join(card['classes'])} per step at "
             f"{card['step_hz']:g} Hz, events by the rules below; imu_model.pt is the same network on the IMU "
             "(the reference).", "", "## Training data", "",
             f"- dataset identity `{td['identity']}`, {td['n_drives']} simulated drives ({split_counts}), "
             f"{td['n_train_steps']} train steps, median {td['fps']:g} fps",
             f"- recipe hash `{recipe.get('recipe_hash', '-')}`: `{json.dumps(recipe.get('recipe', recipe))}`",
             f"- estimator: method `{card['method']}`, motion {json.dumps(card['motion'])}", "",
             "## Event rules (override the threshold with `pipeline score --threshold`)", "",
             f"`{json.dumps(card['rules'])}`", "",
             f"## Held-out drives of the training distribution ({metrics['evaluated_split']} split, from cached "
             "features)", "", _metrics_table(metrics), ""]
    if any("r" not in metrics[k]["event"]["severity"] for k in ("camera", "imu") if k in metrics):
        lines += ["This model's training run predates the severity MAE, r and no-skill figures; `pipeline evaluate` "
                  "on the same test split gives them.", ""]
    if shift and shift.get("model_sha256") == sha:
        lines += ["## Under shift (`python bench/bench_shift.py`, each video scored as `pipeline score` does)", "",
                  shift_table(shift), ""]
    else:
        lines += ["## Under shift", "", "Not measured for this model file yet: run `python bench/bench_shift.py`.", ""]
    if found and found.get("model_sha256") == sha and found.get("own_dataset") and found.get("split") == "test":
        lines += ["## Which defects it finds, by crossing speed and road (`python bench/bench_detectability.py`, "
                  f"{found['split']} split)", "", found_table(found), "",
                  FOUND_NOTE.format(quiet_s=found.get("quiet_s", 1.5)), ""]
    lines += ["## Known limits", "", *[f"- {x}" for x in (*false_alarm_limit(metrics), *KNOWN_LIMITS)], ""]
    path = layout.BUNDLED_CARD.at(model_dir)
    atomic_write_text(path, "\n".join(lines))
    return path


def false_alarm_limit(metrics: dict) -> list[str]:
    """The known limit of false events on smooth road, with the camera model's own figure."""
    rate = metrics.get("camera", {}).get("false_events_per_smooth_hour")
    if rate is None:
        return []
    gate = metrics["camera"].get("rules", {}).get("sd_gate", 0.0)
    seen = metrics["camera"].get("false_events")
    counted = (f" ({seen['n']} in {seen['smooth_hours']:.2f} h; 95 % interval {seen['per_hour_95'][0]:.1f}-"
               f"{seen['per_hour_95'][1]:.1f} per hour)" if seen and seen.get("per_hour_95") else "")
    gated = (f"its rules drop events where the estimator's pitch-rate sd reaches {gate:g} times the video's median"
             if gate else "its rules drop no event for the estimator's pitch uncertainty (sd gate 0)")
    return [f"False alarms: at the card's threshold the camera model reports {rate:.0f} bumps or potholes per hour "
            f"of smooth road that are not there{counted}, on held-out drives of its own distribution; {gated}. "
            "A map for a maintenance crew may rather take a higher `pipeline score --threshold` or a tighter "
            "`--sd-gate`; `pipeline evaluate` prints both trade-offs."]


KNOWN_LIMITS = (
    "Trained on simulated drives only (MuJoCo scenes, procedural textures); real footage differs in ways the "
    "simulator does not model (rain, night, compression artefacts of specific dashcams, rolling shutter).",
    "The camera's speed estimate feeds the rear-axle rule and the IRI segmenting (a GPS receiver's speed replaces "
    "it in `score --gps`); a hood or overlay that biases the forward step (see the estimator's fidelity bench) "
    "biases both. On lossy video of flat or dark road the codec can freeze the road band, and the camera then "
    "reads the car as nearly still (under 1 m/s the speed counts as unknown): `bench/bench_codec_freeze.py` "
    "measures how often.",
    "Severity is the height or depth the network infers from the car's response; a car much stiffer or softer "
    "than the training range reads defects too large or too small. Judge it by its r and against the no-skill "
    "error (answering every defect with the median): pothole depths have followed the truth barely or not at "
    "all, bump heights roughly.",
    "Steps whose flow is unusable are `unknown`; a video of mostly unusable flow yields no events, not a clean road.",
    "H.264 coded at a QP of 42 or more (very low bitrate) holds about a fifth of the camera's pitch in its decoded "
    "frames; there the model finds about one defect in four (`low_bitrate`) and reads the road smoother than it "
    "is, and `score` warns and marks those steps `codec_limited` (its map draws them as not measured): there "
    "six in ten truly rough or defect steps read smooth (`bench/bench_codec_qp.py`). The limit is the simulator's "
    "encoder's (x264 superfast with B-frames); x264 at its default preset, and at a constant bitrate at "
    "ultrafast, keep most of the motion to QP 45, so on their video the mark is cautious at 42-45 "
    "(`bench/bench_codec_settings.py`).",
    "A short pothole crossed fast (above about 8 m/s) barely moves the body, and the camera reads the body's "
    "motion: few such potholes are found, and defects on a rough stretch are found less often than on smooth "
    "road. `python bench/bench_detectability.py` gives the shares for a model file; a survey for potholes is "
    "best driven slowly.",
)


FOUND_NOTE = (
    "Found: the share of the true defects crossed in that speed band that the model reports as a bump or "
    "pothole. Peaks: the median largest |a_z| within the event tolerance of the crossing, from the camera and "
    "the camera-mount IMU in the band the models read, and from the raw IMU. Where the camera's peak is a "
    "fraction of the IMU's in the same band, the jolt moves the body by only millimetres, near what the flow "
    "on the road band resolves, and much of its energy lies above the band (the raw IMU's peak): a detector "
    "on the camera's motion finds few such defects, and a survey driven slower finds more. AUC: the chance "
    "that the peak at a true crossing on smooth road exceeds the peak at a time on truly smooth road driven in "
    "the same speed band (every step within {quiet_s:g} s smooth, no rear axle that close), whatever the model "
    "makes of it: 0.5 is no better than chance, 1 a clean separation.")


def found_table(found: dict) -> str:
    """bench_detectability's rows as a Markdown table."""
    def f(v, spec):
        return "-" if v is None else format(v, spec)

    lines = ["| class | speed (m/s) | true defects | camera found | IMU reference found | camera peak (m/s²) | "
             "IMU peak (m/s²) | raw IMU peak (m/s²) | of them on smooth road | camera AUC | IMU AUC |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in found["rows"]:
        lines.append(f"| {r['label']} | {r['lo_mps']:g}-{r['hi_mps']:g} | {r['n']} | {f(r['camera_found'], '.0%')} | "
                     f"{f(r['imu_found'], '.0%')} | {f(r['camera_peak'], '.2f')} | {f(r['imu_peak'], '.2f')} | "
                     f"{f(r['imu_raw_peak'], '.1f')} | {r.get('n_on_smooth', '-')} | {f(r.get('camera_auc'), '.2f')} | "
                     f"{f(r.get('imu_auc'), '.2f')} |")
    by_road = found.get("found_by_road")
    if by_road:
        lines += ["", "| class | road under the crossing | true defects | camera found | IMU reference found |",
                  "|---|---|---|---|---|"]
        for cam, imu in zip(by_road["camera"], by_road["imu"], strict=True):
            lines.append(f"| {cam['label']} | {cam['road']} | {cam['n']} | {f(cam['found'], '.0%')} | "
                         f"{f(imu['found'], '.0%')} |")
    return "\n".join(lines)


def _metrics_table(m: dict) -> str:
    rows = ["| inputs | step macro-F1 | bump F1 | pothole F1 | any-defect F1 | time error p50 (s) | "
            "severity error p50 (cm) | severity MAE (cm) | severity r | no-skill severity MAE (cm) | "
            "IRI error p50 (m/km) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind in ("camera", "imu"):
        if kind in m:
            rows.append(_row(kind, m[kind]))
    return "\n".join(rows)


def _row(name: str, r: dict) -> str:
    e = r["event"]
    sev = e["severity"]

    def f(v, spec=".2f"):
        return "-" if v is None else format(v, spec)

    return (f"| {name} | {f(r['step']['macro_f1'])} | {f(e['bump']['f1'])} | {f(e['pothole']['f1'])} | "
            f"{f(e['defect']['f1'])} | {f(e['time_error_s']['median'])} | "
            f"{f(sev['median_abs_error_cm'], '.1f')} | {f(sev.get('mean_abs_error_cm'), '.1f')} | {f(sev.get('r'))} | "
            f"{f(sev.get('constant_mae_cm'), '.1f')} | "
            f"{f(r['iri']['median_abs_error_m_km'], '.1f')} |")


#: The card shows a severity correlation only over at least this many matched defects.
CARD_MIN_R_PAIRS = 8


def shift_table(shift: dict) -> str:
    rows = ["| shift | what moves | step macro-F1 | any-defect F1 (± SE over drives) | against in_distribution "
            "(± paired SE) | bump F1 | pothole F1 | severity MAE / no-skill MAE (cm) | severity r (matched defects) | "
            "false events per smooth hour | unknown | IMU reference: any-defect F1 |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in shift["rows"].items():
        def f(v, spec=".2f"):
            return "-" if v is None else format(v, spec)
        n = r.get("severity_n")
        sev_r = r.get("severity_r") if n is not None and n >= CARD_MIN_R_PAIRS else None
        se = f" ± {r['event_f1_se']:.2f}" if "event_f1_se" in r else ""
        delta = f"{r['paired_delta']:+.2f} ± {r['paired_delta_se']:.2f}" if "paired_delta" in r else "-"
        rows.append(f"| {name} | {r['moved']} | {f(r['macro_f1'])} | {f(r['event_f1'])}{se} | {delta} | "
                    f"{f(r['bump_f1'])} | "
                    f"{f(r['pothole_f1'])} | {f(r.get('severity_mae_cm'), '.1f')} / "
                    f"{f(r.get('severity_constant_mae_cm'), '.1f')} | {f(sev_r)} ({f(n, 'd')}) | "
                    f"{f(r['false_per_smooth_hour'], '.1f')} | {f(r['unknown_share'], '.0%')} | "
                    f"{f(r.get('imu_event_f1'))} |")
    notes = [f"A severity r over fewer than {CARD_MIN_R_PAIRS} matched defects is not shown. "
             "No-skill MAE: the error of answering every matched defect with the true median."]
    first = next(iter(shift["rows"].values()), {})
    pooled = shift.get("pooled")
    if first.get("drives") is not None:
        notes.append(f"Each dataset holds {first['drives']} drives of {first['duration_s']:g} s"
                     + (f", all drawn from seed {first['seed']}: drive i of a shift has the plan (car, camera, "
                        "imaging, speed) of drive i of in_distribution with one factor moved, and its road's defects "
                        "too unless the factor changes the road's length (speed, car, roughness). The paired SE is "
                        "the difference's own; the pooled SE draws drive i of every dataset together"
                        if pooled and pooled.get("paired") else "")
                     + ".")
    empty = [name for name, r in shift["rows"].items() if r.get("event_f1") is None]
    if empty:
        notes.append(f"{', '.join(empty)} holds no defect: its F1 is undefined (-), every event there is false, and "
                     "its figure is the false events per smooth hour.")
    if pooled:
        notes.append(f"Pooled over the {len(pooled['datasets'])} shifted datasets with defects: {pooled['found']} "
                     f"defects found, "
                     f"{pooled['false']} false, {pooled['missed']} missed; any-defect F1 {pooled['event_f1']:.2f} ± "
                     f"{pooled['event_f1_se']:.2f} (precision {pooled['precision']:.2f}, recall "
                     f"{pooled['recall']:.2f}).")
    return "\n".join(rows) + "\n\n" + " ".join(notes)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bundle", help="build the default model from its recipe and install it into the package")
    p.add_argument("--config", type=Path, default=DEFAULT_RECIPE,
                   help="recipe TOML with [data] and [train] tables")
    p.add_argument("--work", type=Path, default=Path("runs/bundle"), help="folder for the dataset and the model")
    p.add_argument("--workers", type=int, default=2, help="processes for generate and features")
    p.add_argument("--install-to", type=Path, default=layout.BUNDLED_MODEL_DIR,
                   help="where the model is installed (default: inside the package)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pipeline.config import check_int

    recipe = load_recipe(args.config)
    workers = check_int("--workers", args.workers, 1, 256)
    metrics = build(args.work, recipe, workers, Path(args.install_to), quiet=getattr(args, "quiet", False))
    if not getattr(args, "quiet", False):
        from pipeline.train import print_metrics

        print_metrics(metrics)
        print(f"installed into {args.install_to} (model.pt, imu_model.pt, metrics.json, CARD.md)")
    return 0
