"""The replay path imports what a command needs when it needs it (benchmarks/startup.py times it)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Imported on first use only: none of them when the engine module is imported.
LAZY = ("scipy.stats", "scipy.signal", "scipy.optimize", "scipy.linalg", "scipy.special", "pandas", "pyarrow", "tqdm",
        "multiprocessing", "rerun", "ridelog.estimator.adaptive", "ridelog.estimator.kinetic_full")


def _loaded_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", f"import sys\n{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True).stdout
    return set(json.loads(out.splitlines()[-1]))  # the last line: after what the command printed


def test_the_replay_engine_imports_none_of_the_heavy_optional_modules():
    loaded = _loaded_after("import ridelog.cli; import ridelog.replay.engine")
    assert not {m for m in LAZY if m in loaded}


def test_the_estimator_registry_imports_an_estimator_module_when_its_class_is_looked_up():
    loaded = _loaded_after("from ridelog.estimator.registry import resolve; resolve('kinetic')")
    assert "ridelog.estimator.iekf" in loaded
    assert not {"ridelog.estimator.adaptive", "ridelog.estimator.kinetic_full", "scipy.optimize", "scipy.signal"} & loaded


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["replay", "--bogus"], ["replay", "missing.mcap"]])
def test_the_command_line_answers_before_the_heavy_imports(argv, tmp_path):
    code = ("import sys\nfrom ridelog.cli import main\n"
            f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass\n")
    loaded = _loaded_after(code)
    assert not {"numpy", "numba", "scipy", "pandas"} & loaded


def test_the_collector_is_paused_only_by_the_command_line(tmp_path):
    import gc

    from ridelog import startup

    assert gc.isenabled()
    startup.resume()  # nothing paused: nothing to do
    assert gc.isenabled()
    startup.pause()
    assert not gc.isenabled()
    startup.resume()
    assert gc.isenabled()
    gc.unfreeze()


@pytest.mark.slow
def test_a_replay_imports_neither_pandas_nor_scipy_linalg_nor_scipy_special(bump_log, tmp_path):
    """`ridelog replay LOG` (Parquet next to the log) and `-o OUT.csv`: no pandas, no scipy.linalg or
    scipy.special (numba imports scipy's top package and its BLAS module only); the CSV needs no pyarrow."""
    for run, extra in enumerate(([], [], ["-o", str(tmp_path / "r.csv")])):
        code = ("import contextlib, io\nfrom ridelog.cli import main\n"
                f"with contextlib.redirect_stdout(io.StringIO()):\n    main(['replay', {str(bump_log)!r}, '-q', *{extra!r}])\n")
        loaded = _loaded_after(code)
        if run == 0:
            continue  # the kernels and the plants' exponentials cached (a first replay may compute them)
        assert "ridelog.replay.engine" in loaded and "scipy.linalg.cython_blas" in loaded
        assert not {"pandas", "scipy.linalg", "scipy.special", "scipy.stats"} & loaded, {"pandas", "scipy.linalg"} & loaded
        assert ("pyarrow" in loaded) == (not extra)


def test_the_comparison_text_is_pandas_to_string_character_for_character():
    """Random figures (NaN, ±inf, -0.0, rows all NaN, long names) printed without pandas and through it."""
    import numpy as np

    from ridelog.replay.results import BODY_STATE, ComparisonFigures, format_comparison, format_figures

    rng = np.random.default_rng(7)
    for _ in range(200):
        records = []
        for name in rng.choice(["kinetic", "kinematic", "direct", "kinetic-full", "x"], rng.integers(1, 4), replace=False):
            all_nan = rng.uniform() < 0.2
            for window in ("whole", "steady"):
                for state in BODY_STATE:
                    values = []
                    for _ in range(2):
                        u = rng.uniform()
                        values.append(float("nan") if u < 0.05 or (all_nan and window == "steady") else
                                      float(rng.choice([np.inf, -np.inf])) if u < 0.07 else -0.0 if u < 0.1 else
                                      float(rng.choice([1, -1]) * 10.0 ** rng.uniform(-8, 8)))
                    records.append((str(name), window, state, *values))
        figures = ComparisonFigures(tuple(records))
        assert format_figures(figures) == format_comparison(figures.frame())
    assert format_figures(ComparisonFigures()) == format_comparison(ComparisonFigures().frame())


def test_the_tabulated_chi2_quantiles_are_scipys():
    from scipy.special import gammaincinv as scipy_gammaincinv

    from ridelog.estimator.chi2_quantiles import HALF_CHI2_QUANTILES, QUANTILE, gammaincinv
    from ridelog.estimator.divergence import DIVERGENCE_QUANTILE

    assert QUANTILE == DIVERGENCE_QUANTILE
    for dof in range(1, len(HALF_CHI2_QUANTILES) + 3):
        assert gammaincinv(dof / 2, QUANTILE) == float(scipy_gammaincinv(dof / 2, QUANTILE))
    assert gammaincinv(1.5, 0.5) == float(scipy_gammaincinv(1.5, 0.5))


def test_the_discretization_cache_gives_scipys_values_bit_for_bit(tmp_path, monkeypatch):
    import numpy as np

    from ridelog.estimator import plant
    from ridelog.vehicle.discretize import foh_discretize

    rng = np.random.default_rng(3)
    A, B, Qc = rng.normal(size=(5, 5)), rng.normal(size=(5, 4)), np.diag(rng.uniform(size=5))
    monkeypatch.setattr(plant, "DISCRETIZATIONS", plant.DiscretizationCache(tmp_path / "plant"))
    args = (A.tobytes(), B.tobytes(), Qc.tobytes(), A.shape, B.shape, 2_000_000)
    fresh = (*foh_discretize(A, B, 0.002), plant.van_loan_noise(A, Qc, 0.002))
    stored = plant._discretized.__wrapped__(*args)  # computed, and written
    assert len(list((tmp_path / "plant").glob("*.npy"))) == 1
    loaded = plant._discretized.__wrapped__(*args)  # read back
    for f, s, l in zip(fresh, stored, loaded):
        assert f.tobytes() == np.ascontiguousarray(s).tobytes() == l.tobytes() and l.flags.c_contiguous
    (tmp_path / "plant" / next((tmp_path / "plant").glob("*.npy")).name).write_bytes(b"damaged")
    assert all(np.array_equal(a, b) for a, b in zip(plant._discretized.__wrapped__(*args), fresh))


def test_numbas_blas_module_is_loaded_without_scipy_linalg():
    loaded = _loaded_after("from ridelog import startup\nstartup.preload_blas()\nimport scipy.linalg.cython_blas\n"  # as numba does
                           "assert sys.modules['scipy.linalg.cython_blas'].__pyx_capi__['dgemm']")
    assert "scipy.linalg.cython_blas" in loaded and "scipy.linalg" not in loaded
    _loaded_after("from ridelog import startup\nstartup.preload_blas()\nimport scipy.linalg\n"
                  "import numpy as np\nassert np.allclose(scipy.linalg.expm(np.zeros((2, 2))), np.eye(2))")


def test_light_columns_are_written_as_pandas_writes_their_table(tmp_path):
    """Rows of floats (NaN, ±inf, -0.0), ints, booleans and text (commas, quotes): the CSV bytes and the
    Parquet table and schema (pandas metadata) pandas writes."""
    import io

    import numpy as np
    import pandas as pd
    import pyarrow.parquet as pq

    from ridelog.replay.results import write_results
    from ridelog.replay.results_sink import _LightTable, light_columns

    texts = ["kinetic", 'a "quoted", text', "plain", "line\nbreak"]
    rows = [{"t": v, "estimator": texts[i % 4], "n": i - 2, "ok": i % 2 == 0, "x": 1 / 3 * i}
            for i, v in enumerate([0.0, -0.0, float("nan"), float("inf"), -float("inf"), 1e-300, 123456789.123456789])]
    columns = light_columns(rows)
    assert columns is not None and light_columns([{"a": 1}, {"a": 1.0}]) is None and light_columns([{"a": 1}, {"b": 1}]) is None
    df = pd.DataFrame(rows)
    write_results(df, tmp_path / "pandas.csv")
    text = io.StringIO(newline="")
    _LightTable.write_csv(columns, text, header=True)
    assert text.getvalue().encode() == (tmp_path / "pandas.csv").read_bytes()
    write_results(df, tmp_path / "pandas.parquet")
    schema = _LightTable.arrow_schema(columns)
    ours, theirs = _LightTable.arrow_table(columns, schema), pq.read_table(tmp_path / "pandas.parquet")
    assert ours.equals(theirs) and ours.schema.equals(theirs.schema, check_metadata=True)
    assert np.isnan(columns["t"][2]) and ours["t"].null_count == 1


def test_an_accelerometer_replay_imports_no_scipy_signal(bump_log):
    """With the accelerometer settings (kinetic-full's register delay among them, validated when they
    load) the replay of the default estimators imports no scipy.signal (the recorder's road shaping)."""
    from ridelog.paths import ESTIMATOR_DIR

    config = str(ESTIMATOR_DIR / "accelerometer.toml")
    code = ("import contextlib, io\nfrom ridelog.cli import main\n"
            f"with contextlib.redirect_stdout(io.StringIO()):\n    main(['replay', {str(bump_log)!r}, '-q', '--config', {config!r}])\n")
    _loaded_after(code)  # the kernels and the plants' exponentials cached
    loaded = _loaded_after(code)
    assert "ridelog.replay.engine" in loaded
    assert not {"scipy.signal", "scipy.stats", "pandas"} & loaded, {"scipy.signal", "scipy.stats", "pandas"} & loaded
