"""The ``selfpose`` command: a thin layer over library calls.

Each sub-command group lives in its own module and only parses arguments,
calls the library and prints. Errors meant for the user are printed as one
line and exit with status 1; nothing is left half-written.
"""

from __future__ import annotations

import typer

from selfpose.cli.collect import collect
from selfpose.cli.common import run_guarded
from selfpose.cli.dataset import app as dataset_app
from selfpose.cli.estimate import estimate
from selfpose.cli.grasps import app as grasps_app
from selfpose.cli.learn import learn
from selfpose.cli.models import app as models_app
from selfpose.cli.objects import app as objects_app
from selfpose.cli.report import report
from selfpose.cli.run import experiment, loop, run
from selfpose.cli.train import app as train_app
from selfpose.cli.train import codebook_app
from selfpose.cli.world import app as world_app

app = typer.Typer(
    name="selfpose",
    help="Self-supervised 6D object pose estimation for robot manipulation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(objects_app, name="objects")
app.add_typer(world_app, name="world")
app.add_typer(train_app, name="train")
app.add_typer(codebook_app, name="codebook")
app.add_typer(dataset_app, name="dataset")
app.add_typer(grasps_app, name="grasps")
app.add_typer(models_app, name="models")
app.command()(estimate)
app.command()(collect)
app.command()(learn)
app.command()(run)
app.command()(loop)
app.command()(experiment)
app.command()(report)


def main() -> None:
    run_guarded(app)
