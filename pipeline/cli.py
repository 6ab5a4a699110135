"""The ``walklib`` command line: a click group, one small command per stage.

Each command lives in ``pipeline/commands/<name>.py`` as ``command`` and is imported only when used, so
``walklib --help`` is fast and a stage's heavy imports (PyBullet, rerun) load only for that stage.
"""

from __future__ import annotations

import importlib

import click

# name -> one-line help (shown by `walklib --help` without importing the stage)
COMMANDS: dict[str, str] = {
    "synth": "Write a synthetic PhaseSpace capture of a walking person, with its ground truth.",
    "ingest": "Read captures (PhaseSpace CSV, C3D, TRC) into canonical marker tracks.",
    "clean": "Fill gaps and filter noise in ingested marker tracks.",
    "kinematics": "Joint centres, joint angles, gait events, walking parameters, body geometry.",
    "retarget": "Turn a person's walk into a robot walking sample.",
    "verify": "Simulate a sample in PyBullet: does the robot walk it without falling?",
    "library": "Build (or check) the walking-sample library from verified samples.",
    "query": "Rank library samples by similarity to a target walk (S_ret).",
    "follow": "Simulate the robot following a recorded person.",
    "record": "Write rerun recordings (.rrd) of trials, samples and follow trials.",
    "report": "Write the HTML reports.",
    "config": "Inspect the configuration (stamps for make, section hashes).",
}


class LazyGroup(click.Group):
    """A click group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        try:
            module = importlib.import_module(f"pipeline.commands.{cmd_name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"pipeline.commands.{cmd_name}":
                return _not_built(cmd_name)
            raise
        cmd: click.Command = module.command
        return cmd

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        with formatter.section("Commands"):
            formatter.write_dl(list(COMMANDS.items()))


def _not_built(name: str) -> click.Command:
    @click.command(name=name, help=COMMANDS[name] + " (not available in this version)")
    def _cmd() -> None:
        raise click.ClickException(f"the {name} stage is not available in this version of walklib")

    return _cmd


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="walklib")
def main() -> None:
    """walklib: motion capture of walking people -> a library of verified robot walking samples."""


if __name__ == "__main__":
    main()
