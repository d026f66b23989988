"""The `ssrl` command line: generated options, help, errors that name flags, comma lists,
the early checks (Follower names, missing extras, files given for folders), the progress line."""

from __future__ import annotations

import argparse
import dataclasses
import io
import sys

import pytest

import ssrl
from ssrl.cli import PASSTHROUGH, build_parser, main
from ssrl.config import ConfigError, FollowerConfig, parse_list
from ssrl.engine.progress import Progress
from ssrl.experiments.exp1 import Exp1Config
from ssrl.experiments.exp2 import Exp2Config
from ssrl.options import add_options, field_docs, name_flags, options_of
from ssrl.studies.deeprl import TrainConfig
from ssrl.studies.physics import Setup
from ssrl.video.trial import VideoOptions


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    return next(a for a in parser._actions if a.dest == "command").choices


SUBCOMMANDS = sorted(_subparsers())


# -- help, usage, version -------------------------------------------------------------------


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_every_sub_command_has_a_description_and_an_ssrl_usage_line(name, capsys):
    assert main([name, "-h"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: ssrl {name}"), out[:80]
    # The description is the paragraph after the usage lines.
    paragraphs = out.split("\n\n")
    assert len(paragraphs) >= 3 and paragraphs[1].strip(), f"`ssrl {name}` has no description"


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_help_texts_are_the_docstrings_with_no_stray_flag_marks(name, capsys):
    # A field list with no sibling to name once turned every word boundary into "--".
    assert main([name, "-h"]) == 0
    out = capsys.readouterr().out
    assert "----" not in out and "--'" not in out and "(default --" not in out


def test_the_sweep_takes_the_task_s_conditions(capsys):
    assert main(["sweep", "-h"]) == 0
    out = capsys.readouterr().out
    assert "--task-kwargs" in out and "The Leader's learning episodes per Follower" in out


def test_the_top_level_help_lists_every_sub_command(capsys):
    assert main(["-h"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: ssrl ")
    for name in SUBCOMMANDS:
        assert f"    {name}" in out


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"ssrl {ssrl.__version__}"


def test_the_passthrough_studies_are_sub_commands_with_their_own_options(capsys):
    assert set(PASSTHROUGH) <= set(SUBCOMMANDS)
    assert main(["deeprl", "train", "-h"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: ssrl deeprl train")
    assert "--n-envs N" in out and "Environments stepped together" in out


# -- options generated from the dataclasses ----------------------------------------------------

CONFIGS = (Exp1Config, Exp2Config, FollowerConfig, TrainConfig, Setup, VideoOptions)


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_every_config_field_has_a_docstring(cls):
    docs = field_docs(cls)
    assert [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)] == []


def test_an_option_has_the_fields_type_default_and_docstring(capsys):
    sub = _subparsers()["exp1"]
    action = next(a for a in sub._actions if a.dest == "trials_per_phase")
    assert action.option_strings == ["--trials-per-phase"]
    assert action.default == Exp1Config.trials_per_phase
    assert action.help.startswith(field_docs(Exp1Config)["trials_per_phase"])
    assert action.help.endswith(f"(default {Exp1Config.trials_per_phase})")


def test_no_options_give_the_dataclass_defaults():
    for name, cls, fixed in (
        ("exp1", Exp1Config, {"follower": FollowerConfig()}),
        ("exp2", Exp2Config, {}),
    ):
        args = build_parser().parse_args([name])
        (options,) = [o for o in options_of(args) if o.cls is cls]
        assert options.build(args, **fixed) == cls()


def test_a_bool_field_becomes_a_pair_of_flags():
    @dataclasses.dataclass(frozen=True)
    class C:
        norm: bool = True
        """Normalise."""

    p = argparse.ArgumentParser()
    options = add_options(p, C, ["norm"])
    assert options.build(p.parse_args(["--no-norm"])) == C(norm=False)
    assert options.build(p.parse_args([])) == C()


def test_a_field_without_a_docstring_is_refused():
    @dataclasses.dataclass
    class C:
        x: int = 1

    with pytest.raises(TypeError, match="C.x has no docstring"):
        add_options(argparse.ArgumentParser(), C, ["x"])


# -- comma lists ------------------------------------------------------------------------------


def test_one_list_parser_reads_names_integers_and_ranges():
    assert parse_list("ssrl, single") == ("ssrl", "single")
    assert parse_list("single-given,oracle") == ("single-given", "oracle")  # no ranges in names
    assert parse_list("1,3", int) == (1, 3)
    assert parse_list("0-3,8", int, ranges=True) == (0, 1, 2, 3, 8)
    assert parse_list("1,,2,", int) == (1, 2)
    for text, kind, message in [
        ("", str, "empty list"),
        ("1,x", int, "bad item 'x' in '1,x'"),
        ("0-3", int, "bad item '0-3'"),  # ranges only where asked for
    ]:
        with pytest.raises(ConfigError, match=message):
            parse_list(text, kind)
    with pytest.raises(ConfigError, match="runs backwards; write 3-5"):
        parse_list("5-3", int, ranges=True)
    with pytest.raises(ConfigError, match="more than 10 items"):
        parse_list("0-1000000000", int, ranges=True, limit=10)


def test_todays_comma_lists_keep_working():
    args = build_parser().parse_args(
        ["exp1", "--followers", "ssrl,single", "--switch-every", "1,3", "--schedule", "1,2,3"]
    )
    (options,) = [o for o in options_of(args) if o.cls is Exp1Config]
    config = options.build(args)
    assert config.followers == ("ssrl", "single")
    assert config.switch_every == (1, 3)
    assert config.schedule == Exp1Config().schedule
    args = build_parser().parse_args(["sweep", "exp1", "--seeds", "0-3,8"])
    assert args.seeds == (0, 1, 2, 3, 8)


# -- errors name the flag -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["exp1", "--trials-per-phase", "0"], "--trials-per-phase"),
        (["exp1", "--workers", "0"], "--workers"),
        (["exp1", "--switch-every", "1,x"], "--switch-every"),
        (["exp1", "--followers", "ssrl,ssrl"], "--followers"),
        (["exp2", "--episodes", "0"], "--episodes"),
        (["sweep", "exp1", "--seeds", "0", "--trials-per-k", "0"], "--trials-per-k"),
        (["sweep", "exp2", "--seeds", "0", "--exp1-followers", "ssrl,ssrl"], "--exp1-followers"),
        (["sweep", "exp1", "--seeds", "3-1"], "--seeds"),
        (["deeprl", "train", "--steps", "1", "--out", "x", "--k", "0"], "--k"),
        (["exp1", "--task-kwargs", "[1]"], "--task-kwargs"),
    ],
)
def test_errors_name_the_flag(argv, flag, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path / "run")] if "--out" not in argv else argv) == 2
    err = capsys.readouterr().err
    assert flag in err, err
    assert "Config." not in err and "run_exp1." not in err, err
    assert not (tmp_path / "run").exists()


def test_name_flags_rewrites_only_the_options_fields():
    p = argparse.ArgumentParser()
    options = add_options(p, Exp1Config, ["trials_per_phase"])
    message = "Exp1Config.trials_per_phase = 0 is bad; Exp1Config.time_limit too"
    assert (
        name_flags(message, [options]) == "--trials-per-phase = 0 is bad; Exp1Config.time_limit too"
    )


# -- checks before anything runs ----------------------------------------------------------------


def test_a_bad_follower_name_fails_before_any_trial(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["exp1", "--followers", "ssrl,foo.bar:make", "--trials-per-phase", "1"]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--followers: follower 'foo.bar:make': cannot import 'foo.bar'" in err
    assert not out.exists()  # no Follower played a trial
    assert main(["exp2", "--followers", "ssrl,foo.bar:make", "--out", str(out)]) == 2
    assert "cannot import 'foo.bar'" in capsys.readouterr().err
    assert not out.exists()


def test_a_missing_extra_names_its_install_command(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` now fails
    argv = ["deeprl", "train", "--k", "1", "--steps", "8", "--out", str(tmp_path / "t")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err == (
        "ssrl deeprl: error: this needs PyTorch (module 'torch' is not installed): "
        "pip install 'ssrl[sb3]'\n"
    )
    assert not (tmp_path / "t").exists()


def test_every_extra_has_one_spelling_of_its_install_command():
    from ssrl.cli import EXTRAS, extra_message

    for module, (extra, _) in EXTRAS.items():
        e = ModuleNotFoundError(f"No module named {module!r}", name=f"{module}.sub")
        assert extra_message(e).endswith(f": pip install 'ssrl[{extra}]'")
    assert extra_message(ModuleNotFoundError("x", name="not_an_extra")) is None


def test_files_given_for_folders_get_a_message_and_rc_2(tmp_path, capsys):
    afile = tmp_path / "afile.txt"
    afile.write_text("mine\n")
    for argv in (
        ["video", str(tmp_path), "--out", str(afile)],
        ["report", str(afile)],
        ["exp1", "--trials-per-phase", "1", "--out", str(afile)],
        ["sweep", "exp1", "--seeds", "0", "--out", str(afile)],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert f"{afile}: is a file" in err, err
        assert "Errno" not in err
    assert afile.read_text() == "mine\n"


def test_a_file_inside_a_path_is_named(tmp_path):
    from ssrl.cli import folder_message

    afile = tmp_path / "afile.txt"
    afile.write_text("")
    e = NotADirectoryError(20, "Not a directory", str(afile / "summary.json"))
    assert folder_message(e) == f"{afile}: is a file, not a folder"


# -- progress -----------------------------------------------------------------------------------


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


NAMES = ["ssrl", "single", "single-given", "single-told", "oracle"]


@pytest.mark.parametrize("width", [20, 40, 80, 120, 300])
def test_the_progress_line_fits_the_terminal(width):
    stream = _Terminal()
    progress = Progress(NAMES, stream=stream, width=width)
    progress.update("ssrl", 120, 3000, 0.5)
    progress.update("single", 3000, 3000, 0.9)
    progress.update("oracle", 2999, 3000, 1.0)
    lines = stream.getvalue().replace("\r\033[K", "\n").split("\n")
    assert all(len(line) < width for line in lines), [len(x) for x in lines]
    last = [line for line in lines if line][-1]
    if width >= 80:
        assert "single-given waiting" in last or "single-given -" in last
        assert "0/1" not in last


def test_the_progress_in_a_log_is_plain_lines():
    stream = io.StringIO()
    progress = Progress(["ssrl", "oracle"], stream=stream)
    progress.update("ssrl", 1, 10, 0.0)
    progress.update("ssrl", 2, 10, 0.0)  # within 15 s of the last line: not printed
    progress.update("ssrl", 10, 10, 0.5)  # a Follower finishing always is
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2 and "\r" not in stream.getvalue()
    assert lines[-1].endswith("ssrl 10/10 0.50  oracle waiting")


# -- report and video ---------------------------------------------------------------------------


def test_a_report_cell_without_a_value_is_a_dash():
    from ssrl.experiments.report import _cell

    assert _cell([None], 3) == "-"  # a purity the Follower does not have
    assert _cell([..., ...]) == "-"
    assert _cell([0.5, None], 2) == "0.50"
    assert _cell([None], 0, "never") == "never"  # a recovery that never came
    assert _cell([4, None], 0, "never") == "4, 1 never"


def test_a_default_video_job_says_what_it_renders_and_how_long(capsys):
    from ssrl.video.trial import announce, estimate_seconds

    class Run:
        rows = {"ssrl": [], "oracle": []}

        def row(self, follower, trial):
            return {"steps": 159}

    pairs = [("ssrl", 1), ("ssrl", 2), ("oracle", 1), ("oracle", 2)]
    seconds = estimate_seconds(Run(), pairs, 640, 480)
    assert seconds == pytest.approx(4 * 170 / 20)
    assert estimate_seconds(Run(), pairs, 1280, 960) == pytest.approx(4 * seconds)
    announce(Run(), pairs, "videos", 640, 480)
    err = capsys.readouterr().err
    assert "rendering 4 trials (2 Followers" in err and "about 34 s" in err


def test_every_sweep_option_reaches_the_sweep(monkeypatch, tmp_path, capsys):
    from ssrl.experiments import sweep

    got = {}

    def run_sweep(experiment, seeds, out, **kwargs):
        got.update(kwargs, experiment=experiment, seeds=seeds, out=out)
        return {}

    monkeypatch.setattr(sweep, "run_sweep", run_sweep)
    monkeypatch.setattr(sweep, "format_sweep", lambda s: "")
    monkeypatch.setattr(sweep, "exit_code", lambda s: 0)
    argv = ["sweep", "exp2", "--seeds", "0-2", "--out", str(tmp_path / "s"), "--workers", "2"]
    argv += ["--exp1-sweep", "E1", "--from", "F", "--episodes", "3", "--followers", "ssrl"]
    argv += ["--exp1-followers", "ssrl,single", "--trials-per-phase", "5", "--switch-every", "1,3"]
    argv += ["--backend", "local", "--fresh"]
    assert main(argv) == 0
    assert got == {
        "experiment": "exp2",
        "seeds": (0, 1, 2),
        "out": str(tmp_path / "s"),
        "backend": "local",
        "address": None,
        "workers": 2,
        "followers": ("ssrl",),
        "fresh": True,
        "exp1_followers": ("ssrl", "single"),
        "exp1_sweep": "E1",
        "from_dir": "F",
        "episodes": 3,
        "trials_per_phase": 5,
        "switch_every": (1, 3),
    }
