"""The self-made labels against the world's truth: how accurate the robot's own training data is.

The collection's frame hook (evaluation only) appends the truth of every saved
frame to ``truth.jsonl`` beside the dataset; saved images are paired with it in
order. A dataset whose count differs from its truth log (a run resumed after a
kill loses the truth of the scene in progress) is reported, not scored.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from selfpose.data.bop import dataset_scenes, dataset_stats, object_names, read_scene_gt
from selfpose.evaluate.estimation import pose_errors
from selfpose.evaluate.results import Image, Section, Table

TRUTH_LOG = "truth.jsonl"


def label_errors(root: Path, catalog) -> dict[str, list[float]] | None:
    """ADD-S (m) of every saved label of ``root`` per object, or None when the truth log does not pair up."""
    log = Path(root) / TRUTH_LOG
    if not log.is_file():
        return None
    truths = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    names = object_names(root)
    images = [(scene, i, labels) for scene in dataset_scenes(root) for i, labels in sorted(read_scene_gt(scene).items())]
    if len(images) != len(truths):
        return None
    out: dict[str, list[float]] = defaultdict(list)
    for (_, _, labels), truth in zip(images, truths):
        for label in labels:
            name = names[label["obj_id"]]
            if name in truth:
                out[name].append(pose_errors(label["T_cam_obj"], np.array(truth[name]), catalog.get(name)).add_s_m)
    return dict(out)


def _accuracy_rows(errors: dict[str, list[float]]) -> list[list]:
    every = np.array([x for v in errors.values() for x in v])
    rows = [[n, len(v), 1000 * float(np.median(v)), float((np.array(v) < 0.01).mean()), float((np.array(v) > 0.02).mean())] for n, v in sorted(errors.items())]
    if len(every):
        rows.append(["all", len(every), 1000 * float(np.median(every)), float((every < 0.01).mean()), float((every > 0.02).mean())])
    return rows


def _fusion_cost(roots: Sequence[Path]) -> tuple[float, float, list[str], list[str], list[str]]:
    """From the run logs: seconds of scene fusion, seconds of the scenes, each refusal as "object (scene i): why",
    each object fused from its shape alone as "object (scene i): n labelled frames", and each whose voted pose
    fusion turned (step 5) as "object (scene i): the turn"."""
    from selfpose.collect.loop import read_run_log

    fusion_s, scene_s, refused, shape_only, turned = 0.0, 0.0, [], [], []
    for root in roots:
        for r in read_run_log(root):
            fusion_s += r.times.get("fusion", 0.0)
            scene_s += r.times.get("total", 0.0)
            objects = {n: v for n, v in r.fusion.items() if not n.startswith("_")}
            refused += [f"{n} (scene {r.index}): {v['reason']}" for n, v in objects.items() if not v.get("fused")]
            shape_only += [f"{n} (scene {r.index}): {v['labelled']} frames" for n, v in objects.items() if v.get("fused") and v.get("shape_only")]
            turned += [f"{n} (scene {r.index}): {v['turned']}" for n, v in objects.items() if v.get("fused") and v.get("turned")]
    return fusion_s, scene_s, refused, shape_only, turned


def labels_section(roots: Sequence[Path], catalog, stages: dict[str, float], run_dir: Path | None = None, per_frame: Sequence[Path] = ()) -> Section:
    """Yield and accuracy of the collected labels, per object, over every round's dataset (with a contact sheet under ``run_dir``).

    ``per_frame``: the ablation's datasets (the same frames, each labelled alone), scored beside them.
    """
    errors: dict[str, list[float]] = defaultdict(list)
    unscored, images, instances, collect_s = [], 0, 0, 0.0
    for r, root in enumerate(roots, start=1):
        if not (Path(root) / "objects.json").is_file():
            continue
        s = dataset_stats(root)
        images += s.images
        instances += s.instances
        collect_s += stages.get(f"collect-{r}", 0.0)
        e = label_errors(root, catalog)
        if e is None:
            unscored.append(str(root))
            continue
        for n, v in e.items():
            errors[n].extend(v)
    every = np.array([x for v in errors.values() for x in v])
    rows = _accuracy_rows(errors)
    ablation: dict[str, list[float]] = defaultdict(list)
    for root in per_frame:
        if (Path(root) / "objects.json").is_file():
            for n, v in (label_errors(root, catalog) or {}).items():
                ablation[n].extend(v)
    per_hour = images / collect_s * 3600 if collect_s else float("nan")
    fusion_s, scene_s, refused, shape_only, turned = _fusion_cost(roots)
    text = [f"{images} images and {instances} instances collected in {collect_s / 60:.1f} min of collection: {per_hour:.0f} images per hour on this machine "
            "(the paper: about 545 per robot hour). Every saved label is scored against the world's truth of its frame (ADD-S)."]
    if scene_s:
        text.append(f"Scene fusion took {fusion_s:.1f} s of {scene_s / 60:.1f} min of scenes ({100 * fusion_s / scene_s:.1f}%)"
                    + (f"; it refused {'; '.join(refused)}." if refused else "; it refused no object."))
        text.append("Fused from their shape alone (no view's colour passed; depth and silhouette across the views): "
                    + ("; ".join(shape_only) if shape_only else "none") + ".")
        text.append("Turned about one of their axes (the voted pose fit the depth but covered less of what stands there than a turn of it): "
                    + ("; ".join(turned) if turned else "none") + ".")
    if unscored:
        text.append(f"Not scored (truth log does not pair with the saved images, e.g. after a resumed collection): {', '.join(unscored)}.")
    sheets = []
    if run_dir is not None:
        from PIL import Image as PILImage

        from selfpose.data.bop_sheet import contact_sheet

        for r, root in enumerate(roots, start=1):
            if (Path(root) / "objects.json").is_file() and dataset_stats(root).images:
                rel = f"labels/round{r}.png"
                (Path(run_dir) / rel).parent.mkdir(parents=True, exist_ok=True)
                PILImage.fromarray(contact_sheet(root, count=8)).save(Path(run_dir) / rel)
                sheets.append(Image(rel, f"round {r}: saved frames with their self-made labels' outlines"))
    return Section(
        name="labels", title="The self-made labels", order=10, text=text, images=sheets,
        tables=[Table("Label accuracy against the truth (scene fusion)", ["object", "labels", "ADD-S median (mm)", "share < 1 cm", "share > 2 cm"], rows)]
        + ([Table("The ablation: the same frames, each labelled alone (a frame where every object's own pose passed the gate)",
                  ["object", "labels", "ADD-S median (mm)", "share < 1 cm", "share > 2 cm"], _accuracy_rows(ablation))] if ablation else []),
        figures={"images": images, "instances": instances, "collect_s": collect_s, "images_per_hour": per_hour,
                 "add_s_median_mm": 1000 * float(np.median(every)) if len(every) else None,
                 "over_2cm": float((every > 0.02).mean()) if len(every) else None, "fusion_s": fusion_s, "scenes_s": scene_s},
    )
