"""``selfpose demo``: run the main job with what exists of the loop so far."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from selfpose.cli.common import CacheOption, UserError

PROFILES = ("quick", "paper")


def demo(
    profile: Annotated[str, typer.Option(help="quick (minutes on a laptop CPU) or paper (full sizes).")] = "quick",
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out"),
    seed: Annotated[int, typer.Option(help="Seed of the world's scenes.")] = 0,
    cache: CacheOption = None,
) -> None:
    """Build the catalog, tour the world, train perception, estimate poses, collect a short self-labelled dataset; results under --out."""
    from selfpose.cli.estimate import estimate_and_report, world_source
    from selfpose.collect.waypoints import default_view
    from selfpose.estimation.initialization import InitSettings
    from selfpose.evaluate.world_poses import world_pose_errors
    from selfpose.objects.catalog import Catalog
    from selfpose.perception.detector import ObjectDetector
    from selfpose.perception.overlay import segmentation_overlay
    from selfpose.render.contact_sheet import catalog_sheet, save_png
    from selfpose.train.perception import train_perception
    from selfpose.train.profiles import get_profile
    from selfpose.world.config import WorldConfig
    from selfpose.world.factory import make_world
    from selfpose.world.tour import run_tour

    if profile not in PROFILES:
        raise UserError(f"--profile must be one of {', '.join(PROFILES)}; got {profile!r}")
    prof = get_profile(profile)
    out.mkdir(parents=True, exist_ok=True)
    catalog = Catalog(cache)

    typer.echo("1/6 object catalog")
    models = catalog.build_all(progress=True)
    save_png(catalog_sheet(models, progress=True), out / "catalog.png")
    save_png(catalog_sheet(models, material="physical", progress=True), out / "catalog_physical.png")
    typer.echo(f"    wrote {out / 'catalog.png'} and {out / 'catalog_physical.png'} (what the simulated world shows)")

    typer.echo("2/6 a tour of the simulated world")
    tour = run_tour(out / "world_tour", objects=5, seed=seed, catalog=catalog, cache_dir=cache)
    typer.echo(f"    wrote {len(tour.frames)} frames to {tour.out}" + (f" (skipped unreachable azimuths {tour.skipped})" if tour.skipped else ""))

    typer.echo(f"3/6 perception networks of the {prof.name} profile (trained on synthetic images, or reused from the cache)")
    perception = train_perception(prof, catalog, cache_dir=cache, progress=True)

    typer.echo("4/6 segmentation of a world snapshot")
    detector = ObjectDetector(perception.segmentation, perception.classes, perception.image_size)
    with make_world(WorldConfig(seed=seed), catalog, cache) as world:
        world.workspace.present(names=list(prof.objects), seed=seed)
        view = default_view(world.workspace.centre)
        world.robot.move_camera_look_at(view.eye, view.target, view.up)
        frame = world.camera.capture()
        seg = detector(frame.rgb, frame.depth)
        save_png_array(segmentation_overlay(frame.rgb, seg, perception.classes), out / "segmentation.png")
        found = ", ".join(f"{perception.classes[d.label - 1]} ({d.score:.2f})" for d in seg.detections) or "nothing"
        typer.echo(f"    detected: {found}\n    wrote {out / 'segmentation.png'}")

        typer.echo("5/6 pose initialization on the same snapshot (errors against the world's truth)")
        names = world.workspace.names()
        estimate_and_report(out / "estimate", prof.name, perception, frame.rgb, frame.depth, frame.K, names, InitSettings(),
                            source=world_source(seed, frame, names), save_frame=True, cache=cache,
                            score=lambda results: world_pose_errors(world, frame, results, perception.models))

    typer.echo(f"6/6 the robot labels its own data: {DEMO_SCENES} scenes (curriculum, tracking over way points, push and grasp)")
    collect_demo(out / "dataset", prof, perception, catalog, seed, cache)


DEMO_SCENES = 3
DEMO_FRAME_STEP_DEG = 20.0


def collect_demo(root: Path, prof, perception, catalog, seed: int, cache) -> None:
    """A short collection into ``root`` (started afresh), then its stats and contact sheet."""
    import shutil
    from dataclasses import replace

    from PIL import Image

    from selfpose.collect.interaction import Interactor
    from selfpose.collect.loop import Collector, CollectSettings, Curriculum
    from selfpose.collect.waypoints import DEFAULT_POLICY
    from selfpose.data.bop import dataset_stats
    from selfpose.data.bop_sheet import contact_sheet
    from selfpose.estimation.initialization import PoseInitializer
    from selfpose.render.contact_sheet import save_png
    from selfpose.world.config import WorldConfig
    from selfpose.world.factory import make_world

    if root.exists():
        shutil.rmtree(root)
    names = list(prof.objects)
    settings = CollectSettings(scenes=DEMO_SCENES, curriculum=Curriculum(single_object_scenes=1, clutter_objects=min(3, len(names))),
                               policy=replace(DEFAULT_POLICY, frame_step_deg=DEMO_FRAME_STEP_DEG), seed=seed)
    with make_world(WorldConfig(seed=seed), catalog, cache) as world, PoseInitializer(perception, cache_dir=cache) as init:
        interactor = Interactor(world.robot, world.camera, world.workspace, perception.models, cache_dir=cache)
        summary = Collector(world.robot, world.camera, world.workspace, init, interactor, settings).run(root, names)
    s = dataset_stats(root)
    per = ", ".join(f"{n} {c}" for n, c in s.instances_per_object.items()) or "none"
    moves = ", ".join(f"{r.interaction['kind']} {'ok' if r.interaction['success'] else r.interaction['reason']}" for r in summary.records if r.interaction)
    typer.echo(f"    {s.scenes} scenes saved, {s.images} images, {s.instances} instances ({per}); {summary.interventions} human intervention{'' if summary.interventions == 1 else 's'}; interactions: {moves or 'none'}")
    if s.images:
        save_png(Image.fromarray(contact_sheet(root, count=8)), root / "labels.png")
        typer.echo(f"    wrote {root} (BOP format; `selfpose dataset stats {root}`) and {root / 'labels.png'}")
    else:
        typer.echo(f"    no frame passed the gate; the run log {root / 'collect_log.jsonl'} says why")


def save_png_array(image, path: Path) -> None:
    from PIL import Image

    from selfpose.render.contact_sheet import save_png

    save_png(Image.fromarray(image), path)
