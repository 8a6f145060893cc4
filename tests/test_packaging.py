"""The distribution: a plain wheel carries the MJCF models and finds them without the checkout."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(out), str(ROOT)], check=True, capture_output=True)
    (whl,) = out.glob("symoden_bench-*.whl")
    return whl


def test_wheel_carries_packages_models_and_script(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    for xml in ("pendulum", "cartpole", "acrobot", "cartpole-fa", "acrobot-fa", "scene"):
        assert f"symoden_bench/mjcf/{xml}.xml" in names
    assert "baselines/__init__.py" in names and "symoden_bench/systems/base.py" in names
    for preset in ("smoke", "quick", "paper", "sizes", "tau", "hnn", "stress"):
        assert f"symoden_bench/presets/{preset}.toml" in names
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "symoden-bench = symoden_bench.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()


def test_installed_wheel_loads_every_model_from_inside_the_package(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = ("import symoden_bench.systems as S; print(S.mjcf_dir());"
            "from symoden_bench import sweep; assert sweep.load('paper').runs();"
            "[S.load(n).simulate([[0.1] * S.load(n).nq], [[0.0] * S.load(n).nq], "
            "[[1.0] * S.load(n).nu], 2) for n in S.names()]")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
                         check=True).stdout.strip()
    assert Path(out) == site / "symoden_bench" / "mjcf"


@pytest.mark.parametrize("old, new, name", [("field", "models.base", "VectorField"),
                                            ("nn", "models.layers", "MLP")])
def test_the_old_module_names_still_import_with_a_deprecation_warning(old, new, name):
    code = ("import warnings\n"
            "with warnings.catch_warnings(record=True) as seen:\n"
            "    warnings.simplefilter('always')\n"
            f"    from symoden_bench.{old} import {name} as moved\n"
            f"from symoden_bench.{new} import {name}\n"
            f"assert moved is {name}\n"
            "assert [w.category for w in seen] == [DeprecationWarning], seen\n"
            "print(seen[0].message)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert f"symoden_bench.{new}" in out.stdout


def test_help_imports_neither_torch_nor_mujoco():
    """``symoden-bench --help`` builds no command's arguments, so it loads neither (it took
    ~2 s when it did); a command's own --help still lists its choices."""
    code = ("import sys\nfrom symoden_bench.cli import main\ntry:\n    main(['--help'])\n"
            "except SystemExit:\n    pass\nprint(sorted(m for m in ('torch', 'mujoco') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout
    assert "train one model family" in out and "speed benchmarks" in out
    assert out.strip().splitlines()[-1] == "[]", out
    train = subprocess.run([sys.executable, "-m", "symoden_bench", "train", "--help"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout
    assert "symoden, unstructured, naive" in train and "(default: 1000)" in train
