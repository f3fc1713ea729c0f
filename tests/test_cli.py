"""The `tcsr` command line (cli/): commands, exit codes, and solver parameters
from the configuration's schema (flags, --set, strict values)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from cli.base import Command, join_variadic
from cli.main import main
from cli.parameters import parameter_options, parse_value
from solver.config import parameter_schema

COMMANDS = ["reconstruct", "evaluate", "sample", "serve", "submit", "status", "download",
            "token", "worker"]

# The shape the typed configuration's schema takes: dotted keys, a public set,
# choices and bounds.
NESTED = {
    "model.code_size": {"type": "int", "default": 256, "description": "code size", "public": True,
                        "minimum": 1, "maximum": 4096},
    "model.encoder_widths": {"type": "list[int]", "default": [64, 128], "description": "widths",
                             "public": False},
    "schedule.lr_drops": {"type": "list[float]", "default": [0.9], "description": "drops",
                          "public": True},
    "losses.frame_offsets": {"type": "bool", "default": True, "description": "offsets",
                             "public": True},
    "runtime.device": {"type": "str", "default": "auto", "description": "device", "public": True,
                       "choices": ["auto", "cpu", "cuda"]},
    "advanced.uv_gain": {"type": "float", "default": 11.0, "description": "gain", "public": False},
}


def _command(schema: dict) -> click.Command:
    options = parameter_options(schema, section="solver parameters")

    @click.command(cls=Command)
    def show(**values: object) -> None:
        click.echo(json.dumps(options.overrides(values), sort_keys=True))

    show.params.extend(options.params)
    return show


def _run(schema: dict, *args: str) -> tuple[int, str]:
    result = CliRunner().invoke(_command(schema), list(args))
    return result.exit_code, result.output


def test_help_lists_every_command_in_order(capsys) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: tcsr")
    listed = [line.split()[0] for line in out.split("commands:")[1].splitlines() if
              line.startswith("  ") and not line.startswith("   ")]
    assert listed == COMMANDS
    assert main([]) == 0 and "commands:" in capsys.readouterr().out


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command, capsys) -> None:
    assert main([command, "--help"]) == 0
    assert capsys.readouterr().out.startswith(f"usage: tcsr {command}")


def test_usage_errors_exit_2(capsys) -> None:
    assert main(["nosuch"]) == 2
    assert main(["reconstruct"]) == 2  # no input, no -o
    assert main(["sample", "nosuch", "-o", "x"]) == 2
    assert "nosuch" in capsys.readouterr().err


def test_nested_schema_flags_and_set() -> None:
    code, out = _run(NESTED, "--code-size", "32", "--lr-drops", "0.5", "0.8",
                     "--frame-offsets", "off", "--device", "cpu",
                     "--set", "model.encoder_widths=16,32", "--set", "advanced.uv_gain=2")
    assert code == 0, out
    assert json.loads(out) == {"model.code_size": 32, "schedule.lr_drops": [0.5, 0.8],
                               "losses.frame_offsets": False, "runtime.device": "cpu",
                               "model.encoder_widths": [16, 32], "advanced.uv_gain": 2.0}
    code, out = _run(NESTED)
    assert code == 0 and json.loads(out) == {}


def test_nested_schema_a_set_after_a_flag_wins() -> None:
    code, out = _run(NESTED, "--set", "model.code_size=8", "--code-size", "4")
    assert code == 0 and json.loads(out) == {"model.code_size": 8}


def test_private_entries_have_no_flag_but_are_listed() -> None:
    code, out = _run(NESTED, "--encoder-widths", "16")
    assert code == 2 and "No such option" in out
    code, out = _run(NESTED, "--help")
    assert code == 0 and "--uv-gain" not in out and "--code-size" in out
    assert "only with --set" in out and "advanced.uv_gain=FLOAT" in out


@pytest.mark.parametrize("args, named", [
    (["--frame-offsets", "maybe"], "losses.frame_offsets"),
    (["--set", "losses.frame_offsets=2"], "losses.frame_offsets"),
    (["--code-size", "1.5"], "model.code_size"),
    (["--set", "model.encoder_widths=16,x"], "model.encoder_widths"),
    (["--set", "model.nosuch=1"], "model.nosuch"),
    (["--set", "model.code_size"], "model.code_size"),  # no "="
])
def test_bad_values_are_usage_errors_naming_the_parameter(args, named) -> None:
    code, out = _run(NESTED, *args)
    assert code == 2 and named in out, out


@pytest.mark.parametrize("args, named", [
    (["--set", "model.code_size=0"], "model.code_size"),  # below the minimum
    (["--device", "tpu"], "device"),  # not a choice
])
def test_values_out_of_the_configurations_range_exit_2_naming_it(args, named, tmp_path,
                                                                 capsys) -> None:
    """Ranges and choices are the configuration's (solver.config), not the CLI's."""
    code = main(["reconstruct", str(tmp_path / "in.npz"), "-o", str(tmp_path / "out"), *args])
    assert code == 2 and f"'{named}'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, value", [
    ("true", True), ("YES", True), ("1", True), ("on", True),
    ("false", False), ("No", False), ("0", False), ("off", False)])
def test_booleans_parse_one_way(text, value) -> None:
    assert parse_value("x", {"type": "bool"}, text) is value


def test_lists_take_commas_or_spaces() -> None:
    spec = {"type": "list[float]"}
    assert parse_value("x", spec, "0.5, 0.9") == parse_value("x", spec, "0.5 0.9") == [0.5, 0.9]
    with pytest.raises(ValueError, match="'x'"):
        parse_value("x", spec, "0.5,nan")


def test_words_after_a_list_flag_join_until_the_next_option() -> None:
    flags = {"--widths"}
    assert join_variadic(["--widths", "16", "32", "-o", "out", "in"], flags) == \
        ["--widths", "16 32", "-o", "out", "in"]
    assert join_variadic(["--widths", "-1", "-2.5", "--x"], flags) == \
        ["--widths", "-1 -2.5", "--x"]
    assert join_variadic(["--", "--widths", "1"], flags) == ["--", "--widths", "1"]


def test_the_public_parameters_have_their_own_flags() -> None:
    schema = parameter_schema()
    options = parameter_options(schema, section="s")
    assert sorted(options.flags.values()) == sorted(k for k, spec in schema.items()
                                                    if spec["public"])
    assert "schedule.iterations" in options.flags.values()
    assert "model.code_size" not in options.flags.values()  # advanced: --set only


def test_two_entries_with_one_flag_are_refused() -> None:
    clash = {"a.seed": {"type": "int", "default": 0, "description": "", "public": True},
             "b.seed": {"type": "int", "default": 0, "description": "", "public": True}}
    with pytest.raises(ValueError, match="--seed"):
        parameter_options(clash, section="s")
    with pytest.raises(ValueError, match="--seed"):
        parameter_options({"seed": clash["a.seed"]}, section="s", taken=("--seed",))


def test_reconstruct_bad_bool_is_an_error(tmp_path, capsys) -> None:
    code = main(["reconstruct", str(tmp_path / "in.npz"), "-o", str(tmp_path / "out"),
                 "--set", "start.align_frames=maybe"])
    assert code == 2 and "start.align_frames" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("method", ["nricp", "cc"])
def test_glb_without_a_surface_is_refused_before_running(method, tmp_path, capsys) -> None:
    code = main(["reconstruct", str(tmp_path / "in.npz"), "-o", str(tmp_path / "out"),
                 "--method", method, "--glb"])
    assert code == 2
    assert "--glb" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_nothing_imports_cli() -> None:
    """cli/ sits above the libraries: solver, service and worker never import it."""
    root = Path(__file__).resolve().parents[1]
    offenders = [str(path.relative_to(root)) for package in ("solver", "service", "worker")
                 for path in (root / package).rglob("*.py")
                 if any(line.lstrip().startswith(("import cli", "from cli"))
                        for line in path.read_text().splitlines())]
    assert offenders == []


def test_help_does_not_load_torch() -> None:
    code = ("import sys; from cli.main import main; main(['reconstruct', '--help']); "
            "print('torch' in sys.modules, file=sys.stderr)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0 and result.stderr.strip() == "False", result.stderr
