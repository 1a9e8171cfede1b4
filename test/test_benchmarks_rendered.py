"""BENCHMARKS.md's tables are the ones benchmarks/render_benchmarks.py renders from the committed results files."""
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("render_benchmarks", ROOT / "benchmarks" / "render_benchmarks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_benchmarks_tables_match_their_results_files(capsys):
    assert _module().main(["--check"]) == 0, capsys.readouterr().err


def test_every_block_names_a_renderer():
    rb = _module()
    names = [m.group("name") for m in rb.BLOCK.finditer((ROOT / "BENCHMARKS.md").read_text())]
    assert names and set(names) <= set(rb.RENDERERS)


def test_blocks_are_replaced_in_place_and_changes_named():
    rb = _module()
    text = ("# A\n\nprose stays\n<!-- rendered: one -->\nold table\n<!-- /rendered -->\nbetween\n"
            "<!-- rendered: two -->\n| same |\n<!-- /rendered -->\nend\n")
    new, changed = rb.render_text(text, {"one": lambda: "| new |", "two": lambda: "| same |\n"})
    assert new == text.replace("old table", "| new |")
    assert changed == ["one"]
    assert rb.render_text(new, {"one": lambda: "| new |", "two": lambda: "| same |"}) == (new, [])
