"""``selfpose estimate``: the 6D pose of every named object in one RGB-D frame, with a picture of the result.

The frame comes from the simulated world (``--world``), a frame folder
(``--frame``) or a BOP scene (``--bop --image``). Everything the user can get
wrong is checked before networks are loaded or a world is built; the results
are written under ``--out`` file by file through a temporary name.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from selfpose.cli.common import CacheOption, UserError
from selfpose.cli.models import ModelsOption, resolve_models, set_objects
from selfpose.cli.train import ProfileOption

DEFAULT_WORLD_OBJECTS = 5
POSES_FILE = "poses.json"
OVERLAY_FILE = "overlay.png"


def estimate(
    out: Annotated[Path, typer.Option("--out", help="Output folder (created): poses.json, overlay.png; with --world also the frame.")],
    world: Annotated[bool, typer.Option("--world", help="Source: a fresh frame of the simulated world (the standard view).")] = False,
    objects: Annotated[int | None, typer.Option("--objects", help=f"--world: put out this many objects, the profile's first (default {DEFAULT_WORLD_OBJECTS}).")] = None,
    name: Annotated[list[str] | None, typer.Option("--name", help="--world: put out this object (repeatable); overrides --objects.")] = None,
    seed: Annotated[int, typer.Option("--seed", help="--world: seed of the world and of the object layout.")] = 0,
    frame: Annotated[Path | None, typer.Option("--frame", help="Source: a frame folder with rgb.png, depth.png (uint16 mm) and K.json.")] = None,
    bop: Annotated[Path | None, typer.Option("--bop", help="Source: a BOP scene folder (scene_camera.json, rgb/, depth/); needs --image.")] = None,
    image: Annotated[int | None, typer.Option("--image", help="--bop: the image id.")] = None,
    object_names: Annotated[list[str] | None, typer.Option("--object", help="--frame, --bop: an object on the table (repeatable; required).")] = None,
    profile: ProfileOption = "quick",
    particles: Annotated[int | None, typer.Option("--particles", help="Particles of the filter around a detection (default: the filter's setting).")] = None,
    rgbd: Annotated[bool, typer.Option("--rgbd", help="RGB-D filter: the particles' likelihood compares depth as well.")] = False,
    no_refine: Annotated[bool, typer.Option("--no-refine", help="Skip the SDF refinement after the filter.")] = False,
    method: Annotated[str, typer.Option("--method", help="rbpf: the particle filter (the paper's); posecnn: PoseCNN's direct regression, the baseline it is compared with.")] = "rbpf",
    refine: Annotated[bool, typer.Option("--refine", help="--method posecnn: SDF-refine the regressed poses as the filter's are (PoseCNN + ICP's analogue).")] = False,
    budget: Annotated[float | None, typer.Option("--budget", help="Seconds per object for re-initializing failed poses (default: the loop's setting).")] = None,
    evaluate: Annotated[bool, typer.Option("--evaluate", help="--world only: ADD, ADD-S, rotation and translation errors against the world's truth.")] = False,
    models: ModelsOption = None,
    cache: CacheOption = None,
) -> None:
    """Estimate the 6D pose of every named object in one RGB-D frame; write poses.json and overlay.png under --out."""
    from selfpose.objects.catalog import Catalog

    source = _check_source(world, frame, bop, image, evaluate, objects, name, object_names)
    prof = _profile(profile)
    settings = _method_settings(method, refine, particles, rgbd, no_refine, budget)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a folder")
    catalog = Catalog(cache)
    known = set_objects(prof, models, catalog, cache)
    if source == "world":
        put_out, distractors = _world_objects(prof, catalog, objects, name, seed, known)
        with _renderer() as renderer:
            perception = _load_perception(prof, catalog, cache, renderer, models)
            head = _load_rotation_head(method, prof, perception, catalog, cache, renderer, models)
            _estimate_in_world(out, prof.name, perception, catalog, put_out, distractors, seed, settings, evaluate, renderer, cache, head=head)
        return

    names = _known_names(object_names, known)
    rgb, depth, K, info = _read_source(frame, bop, image)
    with _renderer() as renderer:
        perception = _load_perception(prof, catalog, cache, renderer, models)
        head = _load_rotation_head(method, prof, perception, catalog, cache, renderer, models)
        estimate_and_report(out, prof.name, perception, rgb, depth, K, names, settings, source=info, renderer=renderer, cache=cache, head=head)


# -- checks before any heavy work ---------------------------------------------------------------

def _check_source(world, frame, bop, image, evaluate, objects, name, object_names) -> str:
    given = [flag for flag, on in (("--world", world), ("--frame", frame is not None), ("--bop", bop is not None)) if on]
    if len(given) != 1:
        raise UserError("give one source: --world, --frame DIR or --bop DIR --image ID" + (f" (got {' and '.join(given)})" if given else ""))
    source = given[0][2:]
    if evaluate and source != "world":
        raise UserError("--evaluate needs --world (only the simulated world knows the true poses)")
    if (image is not None) != (source == "bop"):
        raise UserError("--bop needs --image ID" if source == "bop" else "--image goes with --bop")
    if source == "world":
        if object_names:
            raise UserError("--object is for --frame and --bop; with --world use --name or --objects")
        if objects is not None and objects < 1:
            raise UserError(f"--objects must be at least 1, got {objects}")
    else:
        if name or objects is not None:
            raise UserError(f"--name and --objects go with --world; with --{source} name the objects with --object")
        if not object_names:
            raise UserError(f"--{source} needs the objects on the table: --object NAME (repeatable)")
    return source


def _profile(name: str):
    from selfpose.train.profiles import get_profile

    try:
        return get_profile(name)
    except ValueError as e:
        raise UserError(str(e)) from e


def _settings(particles: int | None, rgbd: bool, no_refine: bool, budget: float | None):
    from dataclasses import replace

    from selfpose.estimation.initialization import InitSettings

    if particles is not None and particles < 1:
        raise UserError(f"--particles must be at least 1, got {particles}")
    if budget is not None and not (math.isfinite(budget) and budget > 0):
        raise UserError(f"--budget must be a positive number of seconds, got {budget}")
    base = InitSettings()
    filt = replace(base.filter, use_depth=rgbd, **({"particles": particles} if particles is not None else {}))
    return replace(base, filter=filt, refinement=not no_refine, **({"time_budget_s": budget} if budget is not None else {}))


METHODS = ("rbpf", "posecnn")


def _method_settings(method: str, refine: bool, particles: int | None, rgbd: bool, no_refine: bool, budget: float | None):
    """The estimator's settings: InitSettings for the particle filter, PoseCNNSettings for PoseCNN."""
    if method not in METHODS:
        raise UserError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if method == "rbpf":
        if refine:
            raise UserError("--refine goes with --method posecnn; the particle filter refines unless --no-refine")
        return _settings(particles, rgbd, no_refine, budget)
    given = [flag for flag, on in (("--particles", particles is not None), ("--rgbd", rgbd), ("--budget", budget is not None), ("--no-refine", no_refine)) if on]
    if given:
        raise UserError(f"{given[0]} is a setting of the particle filter, not of --method posecnn (which refines only with --refine)")
    from selfpose.estimation.posecnn import PoseCNNSettings

    return PoseCNNSettings(refinement=refine)


def _known_names(names: list[str], known: tuple[str, list[str]]) -> list[str]:
    """``names`` checked against what the model set ``known`` (its name, its objects; :func:`set_objects`) knows, each once."""
    set_name, objects = known
    unknown = [n for n in names if n not in objects]
    if unknown:
        raise UserError(f"unknown object {unknown[0]!r}: the networks of {set_name} know {', '.join(objects)} "
                        f"(a catalog object joins them with `selfpose objects add`)")
    if len(set(names)) != len(names):
        raise UserError(f"each object can be named once, got {', '.join(names)}")
    return list(names)


def _world_objects(prof, catalog, count: int | None, names: list[str] | None, seed: int, known: tuple[str, list[str]]) -> tuple[list[str], list[str]]:
    """(objects to put out, those of them the networks do not know): --name, or --objects, the profile's first."""
    import numpy as np

    if names:
        return _known_names(names, known), []
    count = DEFAULT_WORLD_OBJECTS if count is None else count
    first = list(prof.objects)[:count]
    others = [n for n in catalog.names() if n not in known[1]]
    extra = count - len(first)
    if extra > len(others):
        raise UserError(f"--objects {count} is more than the catalog's {len(first) + len(others)} objects the networks do not know and the profile's")
    distractors = [others[i] for i in np.random.default_rng(seed).choice(len(others), size=extra, replace=False)] if extra > 0 else []
    return first + distractors, distractors


def _read_source(frame: Path | None, bop: Path | None, image: int | None):
    """(rgb, depth metres, K, source record) of --frame or --bop; one-line errors for missing or bad files."""
    from selfpose.data.bop import read_image
    from selfpose.data.frame_files import FrameFileError, read_frame

    try:
        if frame is not None:
            rgb, depth, K = read_frame(frame)
            info = {"source": "frame", "folder": str(frame)}
        else:
            rgb, depth, K = read_image(bop, image)
            info = {"source": "bop", "scene": str(bop), "image_id": int(image)}
    except FrameFileError as e:
        raise UserError(str(e)) from e
    return rgb, depth, K, info


def _renderer():
    from selfpose.render.renderer import Renderer

    return Renderer()


def _load_perception(prof, catalog, cache, renderer, models: str | None = None):
    """The networks of ``--models`` (default: the profile's newest set); one-line errors that say how to train them."""
    from selfpose.perception.checkpoint import CheckpointError
    from selfpose.train.registry import RegistryError

    try:
        return resolve_models(prof, models, catalog, cache, renderer)
    except RegistryError as e:
        raise UserError(str(e)) from e  # it says how to train them
    except CheckpointError as e:
        raise UserError(f"{e}; train the {prof.name} profile again: `selfpose train perception --profile {prof.name}`") from e


def _load_rotation_head(method: str, prof, perception, catalog, cache, renderer, models: str | None):
    """PoseCNN's rotation head of the ``--models`` set (None for the particle filter), made first if the set has none."""
    if method != "posecnn":
        return None
    from selfpose.perception.checkpoint import CheckpointError
    from selfpose.train.perception import resolve_set
    from selfpose.train.registry import RegistryError
    from selfpose.train.rotation_head import load_set_rotation_head, set_rotation_head

    try:
        model_set = resolve_set(prof, models, catalog, cache)
        if not model_set.rotation_head:
            how = "trained on synthetic images" if model_set.parent is None else "fine-tuned from its parent's on the set's collected scenes"
            typer.echo(f"PoseCNN's rotation head for model set {model_set.name}: {how} (once; it is cached)")
        model_set = set_rotation_head(model_set, prof, perception.models, cache_dir=cache, renderer=renderer)
        return load_set_rotation_head(model_set, perception)
    except (CheckpointError, RegistryError) as e:
        raise UserError(str(e)) from e


# -- the work ---------------------------------------------------------------------------------

def _estimate_in_world(out, profile_name, perception, catalog, put_out, distractors, seed, settings, evaluate, renderer, cache, head=None):
    """Put the objects out, take the standard view, estimate (and score while the world still holds the truth)."""
    from selfpose.collect.waypoints import default_view
    from selfpose.evaluate.world_poses import world_pose_errors
    from selfpose.world.config import WorldConfig
    from selfpose.world.factory import make_world

    with make_world(WorldConfig(seed=seed), catalog, cache) as w:
        w.workspace.present(names=put_out, seed=seed)
        view = default_view(w.workspace.centre)
        w.robot.move_camera_look_at(view.eye, view.target, view.up)
        f = w.camera.capture()
        names = [n for n in w.workspace.names() if n in perception.objects]
        if distractors:
            typer.echo(f"distractors (unknown to the networks): {', '.join(distractors)}")
        score = (lambda results: world_pose_errors(w, f, results, perception.models)) if evaluate else None
        estimate_and_report(out, profile_name, perception, f.rgb, f.depth, f.K, names, settings,
                            source=world_source(seed, f, w.workspace.names(), distractors), score=score,
                            save_frame=True, renderer=renderer, cache=cache, head=head)


def world_source(seed: int, frame, objects: list[str], distractors: list[str] | tuple[str, ...] = ()) -> dict:
    """The ``frame`` record of poses.json for a world frame (what the robot knows of it: no truth)."""
    return {"source": "world", "seed": seed, "objects": list(objects), "distractors": list(distractors),
            "frame_id": frame.frame_id, "T_base_cam": frame.T_base_cam.tolist()}


def estimate_and_report(out: Path, profile_name: str, perception, rgb, depth, K, names: list[str], settings, *,
                        source: dict, score=None, save_frame: bool = False, renderer=None, cache=None, head=None):
    """Initialize the poses of ``names`` on one frame, print progress and a table, write the results under ``out``.

    ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) metres, ``K`` (3, 3); ``score``, if
    given, maps the results to per-name PoseErrors. ``save_frame`` also writes
    the frame as a frame folder. With a rotation ``head`` (and PoseCNNSettings)
    PoseCNN estimates instead of the particle filter. Returns the results.
    """
    from selfpose.estimation.initialization import PoseInitializer
    from selfpose.estimation.overlay import pose_overlay
    from selfpose.estimation.posecnn import PoseCNNEstimator

    own = renderer is None
    renderer = renderer or _renderer()
    try:
        typer.echo(f"estimating {', '.join(names)}" + (" (PoseCNN)" if head is not None else ""))
        estimator = (PoseCNNEstimator(perception, head, settings, renderer=renderer, cache_dir=cache) if head is not None
                     else PoseInitializer(perception, settings, renderer=renderer, cache_dir=cache))
        with estimator as init:
            try:
                results = init(rgb, depth, K, names, progress=lambda n, message: typer.echo(f"  {n}: {message}"))
            except ValueError as e:
                raise UserError(str(e)) from e
        errors = score(results) if score is not None else None
        picture = pose_overlay(rgb, K, results, perception.models, renderer)
    finally:
        if own:
            renderer.release()
    paths = write_estimate(out, profile_name, results, source, picture, errors=errors, frame=(rgb, depth, K) if save_frame else None)
    typer.echo(results_table(results, errors))
    typer.echo("wrote " + ", ".join(str(p) for p in paths))
    return results


# -- what is written and printed --------------------------------------------------------------

def _number(x) -> float | None:
    """JSON has no NaN or infinity: those become null."""
    return float(x) if x is not None and math.isfinite(float(x)) else None


def pose_record(result, errors=None) -> dict:
    """One object's entry of poses.json: pose (4×4, metres), the gate's verdict, times (s), and errors if scored."""
    v = result.verdict
    rec = {
        "name": result.name,
        "T_cam_obj": None if result.T_cam_obj is None else [[float(x) for x in row] for row in result.T_cam_obj],
        "accepted": bool(v.accepted),
        "reason": v.reason,
        "similarity": _number(v.similarity),
        "depth_error_m": _number(v.depth_error_m),
        "points": int(v.points),
        "depth_agreement": _number(v.agreement),
        "attempts": int(result.attempts),
        "method": result.method,
        "times_s": {**{k: _number(t) for k, t in result.times.items()}, "total": _number(result.total_time)},
    }
    if errors is not None:
        rec["errors"] = {k: _number(x) for k, x in errors.to_dict().items()}
    return rec


def write_estimate(out: Path, profile_name: str, results, source: dict, overlay, *, errors=None, frame=None) -> list[Path]:
    """Write (the frame's rgb.png, depth.png, K.json,) overlay.png and poses.json under ``out``, each atomically.

    ``errors`` maps names to PoseErrors; ``frame`` is (rgb, depth metres, K) to save as a frame folder.
    poses.json comes last: when it is there, everything it refers to is.
    """
    from PIL import Image

    from selfpose.cache import atomic_write_bytes
    from selfpose.data.frame_files import write_frame
    from selfpose.render.contact_sheet import save_png

    out = Path(out)
    written = []
    source = dict(source)
    if frame is not None:
        paths = write_frame(out, *frame)
        source["files"] = {k: p.name for k, p in paths.items()}
        written += list(paths.values())
    written.append(save_png(Image.fromarray(overlay), out / OVERLAY_FILE))
    doc = {"profile": profile_name,
           "objects": [pose_record(r, None if errors is None else errors.get(r.name)) for r in results],
           "frame": source}
    atomic_write_bytes(out / POSES_FILE, (_json_text(doc) + "\n").encode())
    written.append(out / POSES_FILE)
    return written


def _json_text(doc, indent: int = 0) -> str:
    """Indented JSON with every list of plain numbers on one line (a 4×4 pose reads as four rows)."""
    import json

    pad, inner = " " * indent, " " * (indent + 1)
    if isinstance(doc, dict) and doc:
        items = [f"{inner}{json.dumps(str(k))}: {_json_text(v, indent + 1)}" for k, v in doc.items()]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    if isinstance(doc, (list, tuple)) and doc and not all(x is None or isinstance(x, (int, float)) for x in doc):
        return "[\n" + ",\n".join(f"{inner}{_json_text(v, indent + 1)}" for v in doc) + f"\n{pad}]"
    return json.dumps(doc, allow_nan=False)


def results_table(results, errors=None) -> str:
    """A short table: name, verdict, s, e (mm), time (s), and ADD-S (mm) when scored; a failure's reason after it."""
    def num(x, fmt):
        return format(x, fmt) if x is not None and math.isfinite(x) else "-"

    width = max([len("object")] + [len(r.name) for r in results])
    head = f"{'object':<{width}}  verdict       s    e mm  time s" + ("  ADD-S mm" if errors is not None else "")
    lines = [head]
    for r in results:
        v = r.verdict
        line = f"{r.name:<{width}}  {'accepted' if v.accepted else 'failed':<8}  {num(v.similarity, '5.2f'):>5}  {num(v.depth_error_m * 1000, '6.1f'):>6}  {num(r.total_time, '6.1f'):>6}"
        if errors is not None:
            e = errors.get(r.name)
            line += f"  {num(e.add_s_m * 1000 if e is not None else None, '8.1f'):>8}"
        if not v.accepted and v.reason:
            line += f"  {v.reason}"
        lines.append(line)
    return "\n".join(lines)
