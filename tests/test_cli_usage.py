"""Usage errors name the command whose arguments were wrong, with exit code 2 (issue 12).

Before the fix, ``fofro --nope`` said "the following arguments are required: <subcommand>"
and ``fofro sim --nope`` was reported by the top-level parser as "fofro: error: ...".
"""

from __future__ import annotations

import pytest

from fofro.cli import main


def usage_error(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    """The last stderr line of ``fofro ARGV``, which must exit 2."""
    with pytest.raises(SystemExit) as exited:
        main(list(argv))
    assert exited.value.code == 2
    return capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (("sim", "--nope"), "fofro sim: error: unrecognized arguments: --nope"),
        (("sitl", "--speed", "max", "--nope", "x"), "fofro sitl: error: unrecognized arguments: --nope x"),
        (("log", "info", "--nope", "f.mcap"), "fofro log info: error: unrecognized arguments: --nope"),
        (("gcs", "status", "--nope"), "fofro gcs status: error: unrecognized arguments: --nope"),
        (
            ("gcs", "param", "get", "X", "--nope"),
            "fofro gcs param get: error: unrecognized arguments: --nope",
        ),
        (("sim", "extra"), "fofro sim: error: unrecognized arguments: extra"),
    ],
)
def test_unrecognized_arguments_are_reported_by_their_subcommand(
    capsys: pytest.CaptureFixture[str], argv: tuple[str, ...], expected: str
) -> None:
    assert usage_error(capsys, *argv) == expected


def test_an_unknown_top_level_option_is_called_unknown(capsys: pytest.CaptureFixture[str]) -> None:
    line = usage_error(capsys, "--nope")
    assert line.startswith(
        "fofro: error: unknown option --nope (fofro itself takes only -h/--help and --version"
    )
    assert "required" not in line


@pytest.mark.parametrize(
    ("argv", "prog", "option", "subcommand"),
    [
        (("--nope", "sim"), "fofro", "--nope", "fofro sim"),
        # The value of the misplaced option is not taken for the subcommand's name.
        (("--speed", "max", "sitl"), "fofro", "--speed", "fofro sitl"),
        (("--speed=max", "sitl"), "fofro", "--speed=max", "fofro sitl"),
        (
            ("gcs", "--connect", "udpin:127.0.0.1:14550", "status"),
            "fofro gcs",
            "--connect",
            "fofro gcs status",
        ),
        (("gcs", "param", "--timeout", "3", "list"), "fofro gcs param", "--timeout", "fofro gcs param list"),
    ],
)
def test_a_misplaced_subcommand_option_names_the_subcommand(
    capsys: pytest.CaptureFixture[str], argv: tuple[str, ...], prog: str, option: str, subcommand: str
) -> None:
    line = usage_error(capsys, *argv)
    assert line.startswith(f"{prog}: error: unknown option {option} ")
    assert f"the options of '{subcommand}' go after its name" in line


def test_the_top_level_options_and_their_abbreviations_still_work(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--version"], ["--vers"]):
        with pytest.raises(SystemExit) as exited:
            main(argv)
        assert exited.value.code == 0
        assert capsys.readouterr().out.startswith("fofro ")


def test_bad_values_and_missing_subcommands_keep_argparse_messages(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert usage_error(capsys) == "fofro: error: the following arguments are required: <subcommand>"
    assert usage_error(capsys, "gcs") == "fofro gcs: error: the following arguments are required: <action>"
    assert usage_error(capsys, "sim", "--speed", "fast").startswith("fofro sim: error: argument --speed:")


def test_the_installed_command_exits_2_with_the_subcommand_named(fofro) -> None:
    done = fofro("sim", "--nope")
    assert done.returncode == 2
    assert done.stdout == ""
    assert done.stderr.splitlines()[0].startswith("usage: fofro sim ")
    assert done.stderr.strip().splitlines()[-1] == "fofro sim: error: unrecognized arguments: --nope"
