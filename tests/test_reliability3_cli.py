"""The console scripts refused: without their optional extra, one line naming the extra to
install (exit status 2), never a ModuleNotFoundError traceback; and a refused run leaves
no --out behind, nor the parents it created. The extra is hidden from a subprocess
(``sys.modules[name] = None``), so these run in every environment, the extra installed
or not."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

EXTRAS = {
    # script: (modules hidden, the extra its line names, arguments besides --out)
    "lfdo-eval": (("rliable",), "eval", ["--policies", "reference", "--scenarios", "paper"]),
    "lfdo-train": (("stable_baselines3",), "sb3", ["--total-timesteps", "100", "--num-envs", "1",
                                                 "--duration", "1"]),
    "lfdo-sweep": (("ray",), "sweep", ["--classical"]),
    "lfdo-distill": (("stable_baselines3",), "sb3", []),
    "lfdo-attack": (("stable_baselines3",), "sb3", ["train", "--total-timesteps", "100",
                                                  "--duration", "1"]),
    "lfdo-game": (("stable_baselines3",), "sb3", ["play", "--rounds", "1", "--attack-steps",
                                                "100", "--duration", "1"]),
    "lfdo-benchmarl": (("benchmarl",), "benchmarl", ["task=lfdo/train", "algorithm=mappo"]),
}
NO_OUT = {"lfdo-benchmarl"}  # hydra's run directory, not an --out


def console_scripts() -> dict:
    """``[project.scripts]`` of pyproject.toml: name -> ``module:function``."""
    text = (ROOT / "pyproject.toml").read_text()
    section = text.split("[project.scripts]", 1)[1].split("\n[", 1)[0]
    return dict(re.findall(r'^([\w-]+) = "([\w.]+:\w+)"', section, re.M))


def test_every_console_script_is_checked_here():
    assert set(console_scripts()) == set(EXTRAS)


@pytest.mark.parametrize("script", sorted(EXTRAS))
def test_a_console_script_without_its_extra_says_which_to_install(script, tmp_path):
    hidden, extra, argv = EXTRAS[script]
    module, function = console_scripts()[script].split(":")
    out = tmp_path / "new" / "out"
    args = argv if script in NO_OUT else argv + ["--out", str(out)]
    code = (f"import sys\nfor m in {hidden!r}:\n    sys.modules[m] = None\n"
            f"from {module} import {function}\nsys.argv = [{script!r}, *{args!r}]\n"
            f"{function}()\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=tmp_path)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr[-3000:]
    assert len(lines) == 1 and lines[0].startswith(f"{script}: error: "), res.stderr[-3000:]
    assert f"[{extra}]" in lines[0] and "Traceback" not in res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no --out, no hydra outputs/


@pytest.mark.parametrize("script, argv, prefix", [
    ("lfdo-train", ["--order", "3"], "order:"),
    ("lfdo-train", ["--controller", "residual-ppo"], "controller:"),
    ("lfdo-distill", ["--order", "3"], ""),  # or the sb3 extra's line, where it is missing
    ("lfdo-sweep", [], "grid: nothing to sweep"),
])
def test_a_refused_run_leaves_no_out_nor_the_parents_it_created(script, argv, prefix, tmp_path,
                                                                capsys):
    import importlib

    module, function = console_scripts()[script].split(":")
    main = getattr(importlib.import_module(module), function)
    keep = tmp_path / "kept"
    keep.mkdir()
    for out in (tmp_path / "a" / "b" / "out", keep / "out"):
        with pytest.raises(SystemExit) as exc:
            main(argv + ["--out", str(out)])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"{script}: error: {prefix}"), err
        assert sorted(p.name for p in tmp_path.iterdir()) == ["kept"]
        assert keep.is_dir() and not list(keep.iterdir())  # what existed stays
