"""``selfpose world``: placeholder until the simulated world lands."""
import typer

app = typer.Typer(help="The simulated world.", no_args_is_help=True)
