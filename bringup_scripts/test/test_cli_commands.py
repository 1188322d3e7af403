"""The command layer: every command module is a subcommand of `pkm`, listed in `pkm --help`;
a broken command module stops `pkm` with its error; `pkm --help` loads no heavy library."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from bringup_scripts import cli, commands

COMMANDS_DIR = Path(commands.__file__).parent
HELPERS = {"__init__", "common"}


def _pkm(*args: str, code: str = "import sys; from bringup_scripts.cli import main; sys.exit(main())"):
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)


def _help_commands(text: str) -> list[str]:
    """The subcommand names argparse lists under 'positional arguments' of `pkm --help`."""
    block = text.split("positional arguments:", 1)[1].split("options:", 1)[0]
    return re.findall(r"^    (\S+)", block, flags=re.M)


def test_every_command_module_is_listed_once():
    on_disk = sorted(p.stem for p in COMMANDS_DIR.glob("*.py") if p.stem not in HELPERS)
    listed = [m.__name__.rsplit(".", 1)[1] for m in cli.COMMANDS]
    assert sorted(listed) == on_disk, "a module in commands/ is missing from cli.COMMANDS (or the reverse)"
    assert len(set(listed)) == len(listed)
    for m in cli.COMMANDS:
        assert m.NAME and m.HELP and callable(m.add_arguments) and callable(m.run), m.__name__


def test_pkm_help_lists_every_subcommand_in_order():
    p = _pkm("--help")
    assert p.returncode == 0, p.stderr
    names = [m.NAME for m in cli.COMMANDS]
    assert _help_commands(p.stdout) == names
    assert names == ["simulate", "poles", "study", "campaign", "up", "goal", "view", "stop", "recover",
                     "record", "replay", "report", "compare", "animate", "info", "salvage", "identify",
                     "calibrate", "urdf", "demo"]
    for m in cli.COMMANDS:
        assert m.HELP in " ".join(p.stdout.split()), m.NAME


@pytest.mark.parametrize("module", cli.COMMANDS, ids=lambda m: m.NAME)
def test_every_subcommand_parses_its_own_help(module, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([module.NAME, "--help"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: pkm {module.NAME}")


def test_the_full_parser_has_every_option():
    ap = cli.build_parser()
    args = ap.parse_args(["simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15"])
    assert args.func is cli.COMMANDS[0].run and args.shaper == "none" and args.dt == 1e-4
    args = ap.parse_args(["study", "map", "--grid", "20"])
    assert args.study == "map" and args.grid == 20 and args.out == "results/map"


def test_a_broken_command_module_fails_loudly():
    # a command module that cannot be imported must stop pkm, not drop its subcommand
    code = ("import sys; sys.modules['bringup_scripts.commands.poles'] = None\n"
            "from bringup_scripts.cli import main; sys.exit(main())")
    p = _pkm("--help", code=code)
    assert p.returncode != 0
    assert "bringup_scripts.commands.poles" in p.stderr and "usage" not in p.stdout


def test_pkm_help_imports_no_numerical_or_ros_library():
    code = ("import sys, contextlib, io\n"
            "from bringup_scripts.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try: main(['--help'])\n"
            "    except SystemExit: pass\n"
            "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'scipy', 'numba', 'rclpy', 'numpy', "
            "'matplotlib'})\n"
            "print(','.join(heavy))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "", f"pkm --help imported {p.stdout.strip()}"


@pytest.mark.parametrize("argv", [["goal", "0.7", "1.15", "--wiat"], ["study", "table", "--wiat"],
                                  ["campaign", "run", "spec.yaml", "--out", "d", "--threads", "2"],
                                  ["simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--wiat"]],
                         ids=["goal", "study table", "campaign run", "simulate"])
def test_a_mistyped_option_gets_the_subcommands_usage(argv, capsys):
    """argparse leaves a subcommand's unknown options to the top parser, whose usage lists only
    the commands; pkm refuses them with the usage of the (sub)subcommand that was run."""
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    err = capsys.readouterr().err
    name = " ".join(argv[:2] if argv[0] in ("study", "campaign") else argv[:1])
    assert exc.value.code == 2
    unknown = "--threads 2" if argv[0] == "campaign" else "--wiat"
    assert err.startswith(f"usage: pkm {name} ")
    assert f"pkm {name}: error: unrecognized arguments: {unknown}" in err


@pytest.mark.parametrize("module", cli.COMMANDS, ids=lambda m: m.NAME)
def test_every_subcommand_refuses_an_unknown_option_with_its_own_usage(module, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([module.NAME, "--wiat"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.startswith(f"usage: pkm {module.NAME} ")
