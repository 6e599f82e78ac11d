"""Every option and positional of every `plc` subcommand (nested ones too: `plc experiment
bench-push`) has a help text, so `plc SUB --help` explains each of them. A failure names the
subcommand and the option."""

from __future__ import annotations

import argparse

from plc_ctrl.commands.cli import build_parser

# Options defined in plc_ctrl/commands/cli.py and plc_ctrl/commands/client.py, which their owner
# is editing; they are skipped here until they have help. Remove an entry once it has one.
NO_HELP_YET: set[tuple[str, str]] = set()  # (subcommand, option) pairs still without help: none


def _without_help(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(subcommand, option) for every argument of every subparser below ``parser`` that has no help."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _without_help(sub, path + (name,))
        elif path and action.help is not argparse.SUPPRESS and not (action.help or "").strip():
            yield " ".join(path), action.option_strings[-1] if action.option_strings else action.dest


def test_every_option_of_every_subcommand_has_help():
    missing = [f"plc {sub}: {option}" for sub, option in _without_help(build_parser())
               if (sub, option) not in NO_HELP_YET]
    assert not missing, "options without help: " + ", ".join(missing)


def test_the_walk_sees_nested_subcommands_and_positionals():
    parser = argparse.ArgumentParser(prog="t")
    sub = parser.add_subparsers(dest="command")
    a = sub.add_parser("a")
    a.add_argument("--x", help="has help")
    a.add_argument("--y")
    a.add_argument("thing")
    inner = sub.add_parser("b").add_subparsers(dest="inner").add_parser("c")
    inner.add_argument("--z", help="")
    assert sorted(_without_help(parser)) == [("a", "--y"), ("a", "thing"), ("b c", "--z")]


def test_the_option_help_that_states_a_number_states_the_models():
    """ik --method's help gives the enumeration limit in words: it must be the model's."""
    from plc_ctrl.model.ik import AUTO_ENUMERATION_LIMIT

    ik = build_parser()._subparsers._group_actions[0].choices["ik"]
    method = next(a for a in ik._actions if "--method" in a.option_strings)
    assert f"kdtree up to {AUTO_ENUMERATION_LIMIT:,} configurations" in method.help
