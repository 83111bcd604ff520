"""Every default a command's help states is the default the code uses.

The help is walked, not listed by hand: each option of each subcommand whose help says
"default X" is checked against the option's own default, or, when that is None (the real
default is resolved later, by the planner, the service or the handler), against the
constant or behaviour that resolves it. An option that states a default nobody here can
check fails, so that a new help text is either checkable or explained in `RESOLVED`.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest

import planner.config as planner_config
from planner.config import POINT_BASED_MAX_N, ModelConfig, PlannerConfig
from uav_search.cli import build_parser

STATED_DEFAULT = re.compile(r"\bdefault\b:?\s*(?P<text>[^;)]*)", re.IGNORECASE)


def subcommands() -> Iterator[tuple[str, argparse.ArgumentParser]]:
    parser = build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


def expanded_help(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    """The help as `--help` prints it (with `%(default)s` and the like filled in)."""
    if not action.help or action.help == argparse.SUPPRESS:
        return ""
    return parser._get_formatter()._expand_help(action)


def stated_defaults() -> list[tuple[str, argparse.Action, str, Callable[..., int]]]:
    found = []
    for name, parser in subcommands():
        for action in parser._actions:
            match = STATED_DEFAULT.search(expanded_help(parser, action))
            if match:
                found.append((name, action, match.group("text").strip(),
                              parser.get_default("func")))
    return found


def first_token(text: str) -> str:
    """"4; 0: the search decides" -> "4"; "none, keep none" -> "none"."""
    return text.split()[0].rstrip(",.") if text.split() else ""


def same_value(stated: str, value: object) -> bool:
    if isinstance(value, bool) or value is None:
        return stated.lower() == str(value).lower()
    if isinstance(value, int | float):
        try:
            return float(stated.replace(",", "")) == float(value)
        except ValueError:
            return False
    return stated == str(value)


def option(action: argparse.Action) -> str:
    """The option's long name (`--algorithm`, not `-a`)."""
    return max(action.option_strings, key=len) if action.option_strings else action.dest


def config_default(cls: type, name: str) -> object:
    return {f.name: f.default for f in dataclasses.fields(cls)}[name]


# --- defaults the option leaves as None, and what resolves them -----------------------------
# Each check gets the stated text (and the command's handler) and fails unless the text says
# what the code does.

def _levels(text: str, handler: Callable[..., int]) -> None:
    assert first_token(text) == "n"
    assert ModelConfig(variant="field", n=9).n_levels == 9


def _model_start(text: str, handler: Callable[..., int]) -> None:
    from uav_search.commands import _start

    assert "the model's start distribution" in text
    assert _start(argparse.Namespace(start=None, variant="paper")) is None


def _leaf(text: str, handler: Callable[..., int]) -> None:
    from planner.policy import default_leaf

    numbers = [int(v) for v in re.findall(r"n = (\d+)", text)]
    assert numbers, text
    for n in numbers:
        assert default_leaf(ModelConfig(variant="paper", n=n)) == "point-based"
    if "else belief" in text:
        assert numbers == [POINT_BASED_MAX_N]
        assert default_leaf(ModelConfig(variant="paper", n=POINT_BASED_MAX_N + 2)) == "belief"
        assert default_leaf(ModelConfig(variant="field", n=5)) == "belief"


def _guard(text: str, handler: Callable[..., int]) -> None:
    from planner.policy import search_leaf_and_guard

    guard = planner_config.DEFAULT_GUARD
    assert same_value(first_token(text), guard), f"help: {text!r}, DEFAULT_GUARD: {guard}"
    model = ModelConfig(variant="paper", n=7)
    assert search_leaf_and_guard(model, PlannerConfig()) == ("point-based", guard)


def _algorithm(text: str, handler: Callable[..., int]) -> None:
    stated = first_token(text)
    assert same_value(stated, config_default(PlannerConfig, "algorithm"))
    assert f'["{stated}"]' in inspect.getsource(handler)  # `args.algorithm or ["pomcp"]`


def _no_vector_dir(text: str, handler: Callable[..., int]) -> None:
    from policy_io.vector_store import vector_dir_option

    assert first_token(text) == "none"
    assert "vector_dir_option(args.vector_dir, None)" in inspect.getsource(handler)
    assert vector_dir_option(None, None) is None


def _serve_setting(name: str) -> Callable[[str, Callable[..., int]], None]:
    def check(text: str, handler: Callable[..., int]) -> None:
        from service.config import Settings

        assert same_value(first_token(text), Settings.model_fields[name].default)
    return check


def _serve_db(text: str, handler: Callable[..., int]) -> None:
    from service.config import Settings, default_db_path

    assert "the user's data folder" in text
    assert Settings.model_fields["db"].default_factory is default_db_path
    assert default_db_path().parts[-2:] == ("uav-search", "missions.sqlite3")


def _serve_policy_dir(text: str, handler: Callable[..., int]) -> None:
    from service.config import Settings

    assert first_token(text) == "none"
    assert Settings.model_fields["policy_dir"].default is None


def _serve_tiles_dir(text: str, handler: Callable[..., int]) -> None:
    from service.config import Settings

    assert first_token(text) == "none"
    assert Settings.model_fields["tiles_dir"].default is None


def _serve_vector_dir(text: str, handler: Callable[..., int]) -> None:
    from service.config import Settings

    assert "'vectors' beside the mission log" in text
    settings = Settings(db=Path("/srv/log/missions.sqlite3"))
    assert settings.vector_folder == Path("/srv/log/vectors")


def _literal_in_handler(text: str, handler: Callable[..., int]) -> None:
    """A default written as a string in the command's handler: the stated one must be it."""
    assert f'default="{first_token(text)}"' in inspect.getsource(handler), (
        f"{handler.__name__} has no default {first_token(text)!r}")


def _in_handler(says: str, *fragments: str) -> Callable[[str, Callable[..., int]], None]:
    """A default computed by the command's code: the help says `says`, and the module of the
    command's handler holds the code that computes it."""
    def check(text: str, handler: Callable[..., int]) -> None:
        assert says in text, f"help: {text!r}, expected it to say {says!r}"
        source = inspect.getsource(inspect.getmodule(handler))
        for fragment in fragments:
            assert fragment in source, f"{fragment!r} not in {handler.__module__}"
    return check


def _model_flag(field: str, defaults: dict[str, float] | None = None
                ) -> Callable[[str, Callable[..., int]], None]:
    def check(text: str, handler: Callable[..., int]) -> None:
        expected = (defaults or {}).get(field, config_default(ModelConfig, field))
        assert same_value(first_token(text), expected), f"help: {text!r}, model: {expected}"
    return check


def _reproduce_leaf(text: str, handler: Callable[..., int]) -> None:
    from planner.policy import default_leaf

    assert "point-based at n = 7" in text
    assert default_leaf(ModelConfig(variant="paper", n=7)) == "point-based"


def _reproduce_chunk(text: str, handler: Callable[..., int]) -> None:
    from research.reproduce import default_chunk

    pomcp = SimpleNamespace(planner={"algorithm": "pomcp"})
    baseline = SimpleNamespace(planner={"algorithm": "heuristic"})
    assert [int(v) for v in re.findall(r"\d+", text)] == [default_chunk(pomcp),
                                                          default_chunk(baseline)]


def _described(says: str) -> Callable[[str, Callable[..., int]], None]:
    """A default that is a behaviour, not a value: the help must still say it."""
    def check(text: str, handler: Callable[..., int]) -> None:
        assert says in text, f"help: {text!r}, expected it to say {says!r}"
    return check


def _control_socket(text: str, handler: Callable[..., int]) -> None:
    from drone_agent.control import default_control_path

    assert "$XDG_RUNTIME_DIR/uav-search/agent-MISSION.sock" in text
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("XDG_RUNTIME_DIR", "$XDG_RUNTIME_DIR")
        assert str(default_control_path("MISSION")) == (
            "$XDG_RUNTIME_DIR/uav-search/agent-MISSION.sock")


def _login_name(text: str, handler: Callable[..., int]) -> None:
    assert "the login name" in text
    source = inspect.getsource(importlib.import_module("drone_agent.control"))
    assert "getpass.getuser()" in source


def _field_scenarios(text: str, handler: Callable[..., int]) -> None:
    from uav_search.research_commands import DEFAULT_SCENARIOS

    assert DEFAULT_SCENARIOS.is_file()
    assert DEFAULT_SCENARIOS.as_posix().endswith(first_token(text))


def _report_format(text: str, handler: Callable[..., int]) -> None:
    from geo.commands import output_format

    assert text == "from the output's suffix, else html"
    assert output_format(None, Path("summary.PDF")) == "pdf"
    assert output_format(None, Path("mission.kml")) == "kml"
    assert output_format(None, Path("summary.txt")) == output_format(None, None) == "html"
    assert output_format("gpx", Path("summary.pdf")) == "gpx"


MODEL_FLAGS = (("--n", "n"), ("--p-move", "p_move"), ("--obs-accuracy", "obs_accuracy"),
               ("--r-found", "r_found"), ("--r-out", "r_out"), ("--discount", "discount"))


def _resolved() -> dict[tuple[str, str], Callable[[str, Callable[..., int]], None]]:
    from uav_search.research_commands import EXACT_MODEL_DEFAULTS

    table: dict[tuple[str, str], Callable[[str, Callable[..., int]], None]] = {
        ("simulate", "--levels"): _levels,
        ("simulate", "--start"): _model_start,
        ("simulate", "--leaf"): _leaf,
        ("simulate", "--guard"): _guard,
        ("simulate", "--algorithm"): _algorithm,
        ("simulate", "--vector-dir"): _no_vector_dir,
        ("serve", "--host"): _serve_setting("host"),
        ("serve", "--port"): _serve_setting("port"),
        ("serve", "--db"): _serve_db,
        ("serve", "--policy-dir"): _serve_policy_dir,
        ("serve", "--tiles-dir"): _serve_tiles_dir,
        ("serve", "--vector-dir"): _serve_vector_dir,
        ("agent", "--token-in"): _literal_in_handler,
        ("agent", "--vehicle"): _literal_in_handler,
        ("agent", "--journal"): _in_handler("$XDG_STATE_HOME/uav-search/agent-MISSION.jsonl",
                                            '"XDG_STATE_HOME"',
                                            '"uav-search", f"agent-{mission_id}.jsonl"'),
        ("demo", "--target"): _described("drawn from the seed"),
        ("demo", "--port"): _described("a free one"),
        ("exact-optimum", "--pomcp"): _described("its defaults"),
        ("exact-optimum", "--vector-dir"): _no_vector_dir,
        ("reproduce", "--report"): _in_handler("OUT/results.md", 'out / "results.md"'),
        ("reproduce", "--pomcp-episodes"): _in_handler("--episodes", "return args.episodes"),
        ("reproduce", "--leaf"): _reproduce_leaf,
        ("reproduce", "--workers"): _in_handler("one per core",
                                                "args.workers or os.cpu_count()"),
        ("reproduce", "--chunk"): _reproduce_chunk,
        ("reproduce", "--vector-dir"): _in_handler(
            "OUT/vectors", 'vector_dir_option(args.vector_dir, out / "vectors")'),
        ("agent", "--control"): _control_socket,
        ("agent-command", "--mission"): _described("control socket"),
        ("agent-command", "--by"): _login_name,
        ("demo", "--speed"): _described("PX4's takeoff, climb and cruise speeds"),
        ("field-bench", "--scenarios"): _field_scenarios,
        ("field-bench", "--only"): _in_handler("all of the file",
                                               "if args.only else None"),
        ("field-bench", "--search-episodes"): _in_handler(
            "--episodes", "args.search_episodes if searched and args.search_episodes "
            "else args.episodes"),
        ("field-bench", "--workers"): _in_handler("one per core",
                                                  "args.workers or os.cpu_count()"),
        ("field-bench", "--chunk"): _in_handler("4 with a search", "args.chunk or (4 if searched"),
        ("field-bench", "--report"): _in_handler("OUT/field-results.md",
                                                 'out / "field-results.md"'),
        ("search-report", "--format"): _report_format,
        ("team-bench", "--scenarios"): _field_scenarios,
        ("team-bench", "--report"): _in_handler("OUT/team-results.md",
                                                'out / "team-results.md"'),
    }
    for command in ("export-pomdp", "solve-policy", "exact-optimum"):
        defaults = EXACT_MODEL_DEFAULTS if command == "exact-optimum" else None
        for flag, field in MODEL_FLAGS:
            table[(command, flag)] = _model_flag(field, defaults)
    return table


RESOLVED = _resolved()


CASES = stated_defaults()


def test_the_help_states_defaults_at_all() -> None:
    # The walk would pass vacuously on a parser it cannot read.
    assert len(CASES) > 40
    assert {name for name, *_ in CASES} >= {"simulate", "serve", "reproduce", "exact-optimum"}


@pytest.mark.parametrize(("command", "action", "text", "handler"), CASES,
                         ids=[f"{c}{option(a)}" for c, a, _, _ in CASES])
def test_each_stated_default_is_the_codes(command: str, action: argparse.Action, text: str,
                                          handler: Callable[..., int]) -> None:
    check = RESOLVED.get((command, option(action)))
    if check is not None:
        check(text, handler)
        return
    assert action.default is not None, (
        f"{command} {option(action)}: its help states 'default {text}' but the option's "
        "default is None: say in RESOLVED what resolves it")
    assert same_value(first_token(text), action.default), (
        f"{command} {option(action)}: help says default {text!r}, the code {action.default!r}")


@pytest.mark.parametrize("group", ["model", "planner"])
def test_simulate_defaults_are_the_configs(group: str) -> None:
    """simulate's model and planner options default to what ModelConfig and PlannerConfig do."""
    parser = dict(subcommands())["simulate"]
    config = ModelConfig if group == "model" else PlannerConfig
    fields = {f.name: f.default for f in dataclasses.fields(config)
              if f.default is not dataclasses.MISSING}
    checked = 0
    for action in parser._actions:
        if action.dest in fields and action.default is not None:
            assert same_value(str(action.default), fields[action.dest]), (
                f"simulate {option(action)}: {action.default!r}, {config.__name__} "
                f"{fields[action.dest]!r}")
            checked += 1
    assert checked >= 5


def test_a_drifted_default_is_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    """The check fails when the help says one thing and the planner's constant another."""
    [(command, action, text, handler)] = [c for c in CASES
                                          if c[0] == "simulate" and option(c[1]) == "--guard"]
    RESOLVED[(command, "--guard")](text, handler)
    monkeypatch.setattr(planner_config, "DEFAULT_GUARD", planner_config.DEFAULT_GUARD / 2)
    with pytest.raises(AssertionError, match="DEFAULT_GUARD"):
        RESOLVED[(command, "--guard")](text, handler)


def test_an_unexplained_none_default_fails() -> None:
    """A help that states a default the option does not hold, with no entry in RESOLVED."""
    parser = argparse.ArgumentParser()
    action = parser.add_argument("--frobs", default=None, help="frobs (default 3)")
    with pytest.raises(AssertionError, match="RESOLVED"):
        test_each_stated_default_is_the_codes("nothing", action, "3", lambda: 0)
    action = parser.add_argument("--knobs", default=2, help="knobs (default 3)")
    with pytest.raises(AssertionError, match="help says default"):
        test_each_stated_default_is_the_codes("nothing", action, "3", lambda: 0)
