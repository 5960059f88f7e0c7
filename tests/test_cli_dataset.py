"""``selfpose dataset stats`` and ``show`` on a small dataset written by the BOP writer, and their one-line errors."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from selfpose.cli.common import UserError
from selfpose.cli.dataset import app
from selfpose.data.bop_writer import BopWriter
from selfpose.geometry import intrinsics, make_transform
from selfpose.objects.catalog import Catalog
from selfpose.render.context import RendererUnavailable
from selfpose.render.renderer import Renderer

W, H = 160, 120
K = intrinsics(150.0, 150.0, 79.5, 59.5)
NAMES = ("foam_brick", "tomato_soup_can")


@pytest.fixture(scope="module")
def root(tmp_path_factory, cache):
    """A dataset of 2 scenes: 3 images, 5 labels (3 foam_brick, 2 tomato_soup_can)."""
    catalog = Catalog(cache)
    models = {n: catalog.get(n) for n in NAMES}
    root = tmp_path_factory.mktemp("cli-dataset") / "ds"
    try:
        renderer = Renderer()
    except RendererUnavailable as err:  # pragma: no cover - machines without EGL
        pytest.skip(str(err))
    with renderer, BopWriter(root, models, renderer=renderer) as writer:
        for scene_labels in ([["foam_brick", "tomato_soup_can"], ["foam_brick"]], [["foam_brick", "tomato_soup_can"]]):
            with writer.begin_scene() as scene:
                for names in scene_labels:
                    labels = [(n, make_transform(np.eye(3), [0.04 * k - 0.02, 0.0, 0.45])) for k, n in enumerate(names)]
                    out = renderer.render(K, (W, H), [(models[n], T) for n, T in labels])
                    scene.add_image(out.rgb, np.where(out.depth > 0, out.depth, 0.8), K, np.eye(4), labels)
    return root


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_stats_counts_scenes_images_and_instances_per_object(root):
    result = invoke("stats", root)
    assert result.exit_code == 0, result.output
    assert "2 scenes, 3 images, 5 instances" in result.output
    brick = [c.strip() for c in next(line for line in result.output.splitlines() if "foam_brick" in line).split("│")[1:-1]]
    can = [c.strip() for c in next(line for line in result.output.splitlines() if "tomato_soup_can" in line).split("│")[1:-1]]
    assert brick == ["foam_brick", "1", "3", "100%"]
    assert can[:3] == ["tomato_soup_can", "2", "2"]


def test_show_writes_a_contact_sheet(root, tmp_path):
    out = tmp_path / "sheet.png"
    result = invoke("show", root, "--out", out, "--count", 2, "--columns", 2, "--tile-width", 80)
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.output
    with Image.open(out) as im:
        assert im.size == (2 * 80, 60)


@pytest.mark.parametrize("args, message", [
    (("stats", "{tmp}/nothing"), "is not a folder"),
    (("stats", "{tmp}"), "is not a BOP dataset"),
    (("show", "{tmp}", "--out", "{tmp}/s.png"), "is not a BOP dataset"),
    (("show", "{root}", "--out", "{tmp}/s.jpg"), "--out must end in .png"),
    (("show", "{root}", "--split", "test", "--out", "{tmp}/s.png"), "holds no finished scene"),
])
def test_bad_input_is_one_user_error(root, tmp_path, args, message):
    result = invoke(*(a.format(tmp=tmp_path, root=root) for a in args))
    assert result.exit_code != 0
    assert isinstance(result.exception, UserError) and message in str(result.exception)
    assert "\n" not in str(result.exception)
    assert not (tmp_path / "s.png").exists()
