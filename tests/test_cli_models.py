"""``selfpose models list|show`` over a registry, and the one-line error for a set that does not exist."""

from __future__ import annotations

from typer.testing import CliRunner

from selfpose.cli import app
from selfpose.cli.common import user_error_types
from selfpose.train.registry import ModelSet, RegistryError, get_set, lineage, newest_set, register


def _set(name, parent=None, created=0.0, files="/nowhere", experiment=None, **data):
    return ModelSet(name=name, profile="quick", segmentation=f"{files}/seg.pt", autoencoders={"mug": f"{files}/ae.pt"},
                    codebook_step_deg=10.0, parent=parent, data=data or {"kind": "synthetic", "seed": 0}, created=created,
                    steps={"segmentation": 500, "autoencoder mug": 300}, experiment=experiment)


def test_models_list_and_show_give_every_set_with_its_provenance(tmp_path):
    cache = tmp_path / "cache"
    register(_set("quick-synthetic", created=1.0), cache)
    register(_set("quick-r1", parent="quick-synthetic", created=2.0, kind="collected", scenes=["a", "b"], hash="abcdef0123", images=42), cache)
    runner = CliRunner()
    out = runner.invoke(app, ["models", "list", "--cache", str(cache)], env={"COLUMNS": "220"})
    assert out.exit_code == 0, out.output
    lines = [line for line in out.output.splitlines() if "quick-" in line]
    assert "quick-r1" in lines[0] and "42 collected images (2 scenes, abcdef01)" in lines[0] and "quick-synthetic" in lines[1]
    shown = runner.invoke(app, ["models", "show", "quick-r1", "--cache", str(cache)])
    assert shown.exit_code == 0 and "lineage: quick-r1 ← quick-synthetic" in shown.output
    assert [s.name for s in lineage("quick-r1", cache)] == ["quick-r1", "quick-synthetic"]
    assert newest_set("quick", cache) is None  # its checkpoint files do not exist


def test_an_unknown_set_is_a_one_line_error_naming_what_exists(tmp_path):
    cache = tmp_path / "cache"
    register(_set("quick-synthetic"), cache)
    try:
        get_set("quick-r9", cache)
    except RegistryError as e:
        assert "quick-r9" in str(e) and "quick-synthetic" in str(e)
    else:
        raise AssertionError("no error for an unknown set")
    assert RegistryError in user_error_types()
    result = CliRunner().invoke(app, ["models", "show", "bad name!", "--cache", str(cache)])
    assert result.exit_code != 0 and isinstance(result.exception, RegistryError)


def test_the_newest_set_a_command_defaults_to_passes_over_an_experiments_set(tmp_path):
    cache, files = tmp_path / "cache", tmp_path / "files"
    files.mkdir()
    (files / "seg.pt").write_bytes(b"")
    (files / "ae.pt").write_bytes(b"")
    register(_set("quick-synthetic", created=1.0, files=files), cache)
    register(_set("quick-r1", parent="quick-synthetic", created=2.0, files=files, kind="collected", scenes=["a"], hash="ab", images=4), cache)
    # the main job registers Table I's per-frame ablation after the last round: not the loop's newest
    register(_set("quick-r1-per-frame", parent="quick-synthetic", created=3.0, files=files, experiment="Table I: the per-frame ablation",
                  kind="collected", scenes=["b"], hash="cd", images=3), cache)
    assert newest_set("quick", cache).name == "quick-r1"
    out = CliRunner().invoke(app, ["models", "list", "--cache", str(cache)], env={"COLUMNS": "220"})
    assert out.exit_code == 0, out.output
    assert "for Table I: the per-frame ablation" in next(line for line in out.output.splitlines() if "quick-r1-per-frame" in line)
    register(_set("quick-r2", parent="quick-r1", created=4.0, files=files, kind="collected", scenes=["c"], hash="ef", images=5), cache)
    assert newest_set("quick", cache).name == "quick-r2"
