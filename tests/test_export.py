"""Streaming explicit export: directed decimal formatting, chunking, size and memory refusals."""

import dataclasses
import inspect
from decimal import ROUND_CEILING, ROUND_FLOOR, Decimal, getcontext
from fractions import Fraction

import numpy as np
import pytest

from stochsynth._options import DEFAULT_EXPORT_THRESHOLD
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.cli.main import EXIT_USER_ERROR, main
from stochsynth.errors import ExportSizeError, InvalidValueError, MemoryBudgetError
from stochsynth.export import ExportLimits, _files, _rounding, export_imdp, export_prism
from stochsynth.export._export_format import LineBuilder, decimal_field, decimal_parts
from stochsynth.export._prism import parse_size
from stochsynth.spec import scltl_to_dfa
from stochsynth.workflow import export_case, load_case
from support import car_park_regions, car_park_system, car_park_toml, record_progress_bars

getcontext().prec = 800


@pytest.fixture(scope="module")
def car_park():
    sys = car_park_system()
    regions = car_park_regions()
    dfa = scltl_to_dfa("!p2 U p1", atoms=regions.atoms)
    return sys, regions, dfa, Grid(sys.states, (9, 8)), InputGrid.from_box(sys.inputs, 2)


def _lines(field):
    buf, mask = field
    lb = LineBuilder(buf.shape[0], buf.shape[1] + 1)
    lb.field(buf, mask)
    lb.const(b"\n")
    return lb.tobytes().decode().splitlines()


def _exact_digits(p: float, up: bool) -> tuple[int, int]:
    """18 significant digits of the exact binary value of ``p``, by Python's Decimal."""
    d = Decimal(p)
    e = d.adjusted()
    m = int(d.scaleb(17 - e).to_integral_value(ROUND_CEILING if up else ROUND_FLOOR))
    if m == 10**18:
        m, e = 10**17, e + 1
    return m, e


# --------------------------------------------------------------------------------------------
# formatting
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("up", [False, True])
def test_decimal_digits_are_the_exact_truncation(up):
    rng = np.random.default_rng(3)
    p = np.concatenate([10 ** rng.uniform(-30, 0, 3000), 10 ** rng.uniform(-280, -30, 1000),
                        rng.uniform(0.0, 1.0, 1000),
                        [1.0, 0.5, 0.1, 1e-5, 1e-4, 1e-15, 1e-22, 1e-23, 2.0**-53, 1 - 2.0**-53, 1e-280]])
    m, e = decimal_parts(p, up=up)
    for pi, mi, ei in zip(p, m, e):
        assert (int(mi), int(ei)) == _exact_digits(float(pi), up)
        if not up:
            assert float(Decimal(int(mi)).scaleb(int(ei) - 17)) == pi  # reads back as the same float


@pytest.mark.parametrize("up", [False, True])
def test_tiny_values_are_rounded_the_safe_way(up):
    """Below 1e-280 the digits are within 1e-14 (relative), always in the requested direction."""
    rng = np.random.default_rng(4)
    p = np.concatenate([10 ** rng.uniform(-323, -280, 2000), [5e-324, 2.0**-1022, 1e-300]])
    m, e = decimal_parts(p, up=up)
    for pi, mi, ei in zip(p, m, e):
        written = Decimal(int(mi)).scaleb(int(ei) - 17)
        exact = Decimal(float(pi))
        assert (written >= exact) if up else (written <= exact)
        assert 10**17 <= mi < 10**18 and abs(written - exact) <= Decimal("1e-14") * exact


def test_decimal_strings():
    values = [0.0, 1.0, 0.5, 0.25, 0.1, 1e-5, 0.0123, 3e-200, 1.0 / 3.0]
    got = _lines(decimal_field(np.array(values)))
    assert got[:6] == ["0", "1", "0.5", "0.25", "0.100000000000000005", "1.00000000000000008e-05"]
    assert got[6] == "0.0123000000000000001"  # 0.0123 is 0.01230000000000000010547... in binary
    assert got[7].endswith("e-200") and got[8] == "0.333333333333333314"
    up = _lines(decimal_field(np.array(values), up=True))
    assert up[:4] == ["0", "1", "0.5", "0.25"] and up[4] == "0.100000000000000006"
    for s, t, v in zip(got, up, values):
        assert Decimal(s) <= Decimal(v) <= Decimal(t)
        assert float(s) == v  # round-trip
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        decimal_field(np.array([1.5]))


def test_integer_fields_match_str():
    rng = np.random.default_rng(0)
    for top in (9, 10, 2701, 99999, 10**7 + 3):
        v = np.concatenate([[0, top], rng.integers(0, top + 1, 500)])
        lb = LineBuilder(v.size, LineBuilder.int_width(top) + 1)
        lb.integer(v, top)
        lb.const(b"\n")
        assert lb.tobytes().decode().splitlines() == [str(int(x)) for x in v]


def test_parse_size():
    assert parse_size("2GB") == 2 * 10**9
    assert parse_size("500 mb") == 5 * 10**8
    assert parse_size("1.5GiB") == 3 * 2**29
    assert parse_size(1234) == 1234 and parse_size(None) is None
    for bad in ("2 parsecs", "-1GB", "GB", 0, True):
        with pytest.raises(InvalidValueError, match="max_size must be"):
            parse_size(bad)


# --------------------------------------------------------------------------------------------
# streamed files
# --------------------------------------------------------------------------------------------
def _parse_tra(path):
    lines = open(path).read().splitlines()
    return lines[0], [ln.split() for ln in lines[1:]]


@pytest.mark.parametrize("kernel", ["tensor", "exact"])
def test_streamed_rows_equal_the_kernel_rows(tmp_path, car_park, kernel):
    """Against an independent reading of the kernel: entries equal as floats, rows exactly <= 1."""
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel=kernel)
    out = export_prism(ab, dfa, regions, tmp_path / "p", flavour="prism",
                       limits=ExportLimits(threshold=1e-12, chunk_cells=7))
    header, rows = _parse_tra(out.tra)
    assert header == f"{out.n_states} {out.n_choices} {out.n_transitions}" and len(rows) == out.n_transitions
    keys = [(int(r[0]), int(r[1]), int(r[2])) for r in rows]
    assert keys == sorted(keys) and len(set(keys)) == len(keys)  # sorted by source, choice, successor
    nq = len(dfa.states)
    letters = regions.label(g.centers())
    table = np.asarray(dfa.table)
    by_choice = {}
    for (s, c, t), r in zip(keys, rows):
        by_choice.setdefault((s, c), {})[t] = r[3]
    assert len(by_choice) == out.n_choices
    rng = np.random.default_rng(1)
    for cell in rng.choice(g.n_cells, 12, replace=False):
        for u in range(U.n_inputs):
            idx, p = ab.transition_row(int(cell), u)
            keep = p > 1e-12
            for q in range(nq):
                got = by_choice[(int(cell) * nq + q, u)]
                expect = {int(c) * nq + int(table[q, letters[c]]): float(v) for c, v in zip(idx[keep], p[keep])}
                assert {k: float(v) for k, v in got.items() if k != out.sink} == expect
                rest = got.get(out.sink)
                exact_rest = 1 - sum(Fraction(float(v)) for v in p[keep])
                if rest is None:  # no sink entry only when nothing is left
                    assert exact_rest < 1e-13
                else:
                    assert Fraction(Decimal(rest)) <= exact_rest and float(rest) >= float(exact_rest) - 1e-13
    for entries in by_choice.values():  # the written decimals, summed exactly
        assert sum(Decimal(v) for v in entries.values()) <= 1


def test_chunking_does_not_change_a_byte(tmp_path, car_park):
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel="tensor")
    ref = export_prism(ab, dfa, regions, tmp_path / "all", flavour="storm")
    for k in (1, 5, 13):
        other = export_prism(ab, dfa, regions, tmp_path / f"c{k}", flavour="storm", limits=ExportLimits(chunk_cells=k))
        for a, b in ((ref.tra, other.tra), (ref.lab, other.lab), (ref.sta, other.sta)):
            assert a.read_bytes() == b.read_bytes()
    assert ref.n_bytes == sum(p.stat().st_size for p in (ref.tra, ref.lab, ref.sta))
    assert ref.n_bytes <= ref.estimated_bytes <= 1.15 * ref.n_bytes


def test_refused_export_writes_nothing(tmp_path, car_park):
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel="tensor")
    target = tmp_path / "new" / "dir"
    with pytest.raises(ExportSizeError, match=r"estimated .* MB .* above max_size = 0.0 MB \(10000 bytes\)"):
        export_prism(ab, dfa, regions, target, limits=ExportLimits(max_size="10kB"))
    assert not (tmp_path / "new").exists()
    # an existing export is left as it was
    first = export_prism(ab, dfa, regions, tmp_path / "old")
    before = {p.name: p.read_bytes() for p in (tmp_path / "old").iterdir()}
    with pytest.raises(ExportSizeError):
        export_prism(ab, dfa, regions, tmp_path / "old", limits=ExportLimits(threshold=0.0, max_size=first.n_bytes // 2))
    assert {p.name: p.read_bytes() for p in (tmp_path / "old").iterdir()} == before
    fits = export_prism(ab, dfa, regions, tmp_path / "fits", limits=ExportLimits(max_size=first.estimated_bytes))
    assert fits.n_bytes == first.n_bytes


def test_export_refused_for_memory_before_allocating(tmp_path, car_park, monkeypatch):
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel="exact")
    monkeypatch.setattr(_files, "available_memory_bytes", lambda: 10_000)
    with pytest.raises(MemoryBudgetError, match=r"export_prism on 72 cells .* needs an estimated [0-9.,]+ MB"):
        export_prism(ab, dfa, regions, tmp_path / "m")
    assert not (tmp_path / "m").exists()


def test_bad_arguments(tmp_path, car_park):
    """The exporters' own arguments; their limits are checked when the ExportLimits is made (below)."""
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel="exact")
    for export in (export_prism, export_imdp):
        with pytest.raises(InvalidValueError, match=r"^limits must be an ExportLimits, got dict$"):
            export(ab, dfa, regions, tmp_path / "x", limits={"threshold": 0.0})
        with pytest.raises(TypeError, match="threshold"):  # the old keywords are gone
            export(ab, dfa, regions, tmp_path / "x", threshold=0.0)
    assert not (tmp_path / "x").exists()


# --------------------------------------------------------------------------------------------
# the limits of an export (ExportLimits)
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("field, value, message", [
    ("threshold", -1, r"threshold must be a float in \[0, 1\), got -1"),
    ("threshold", 1.0, r"threshold must be a float in \[0, 1\), got 1.0"),
    ("threshold", True, r"threshold must be a float in \[0, 1\), got True"),
    ("threshold", "0.1", r"threshold must be a float in \[0, 1\), got '0.1'"),
    ("max_size", "big", r"max_size must be a size like 2GB, 500MB or 1.5GiB \(units .*\) or a number of bytes, got 'big'"),
    ("max_size", 0, r"max_size must be positive, got 0"),
    ("max_size", True, r"max_size must be a size like 2GB or a number of bytes, got True"),
    ("chunk_cells", 0, r"chunk_cells must be a positive int, got 0"),
    ("chunk_cells", 2.5, r"chunk_cells must be a positive int, got 2.5"),
])
def test_export_limits_refuse_a_bad_value_in_one_line_naming_the_field(field, value, message):
    with pytest.raises(InvalidValueError, match=f"^{message}$") as info:
        ExportLimits(**{field: value})
    assert str(info.value).startswith(field) and "\n" not in str(info.value)


def test_export_limits_hold_the_checked_values():
    limits = ExportLimits(threshold=np.float32(0.25), max_size="2GB", chunk_cells=np.int64(7))
    assert (limits.threshold, limits.max_size, limits.chunk_cells, limits.max_bytes) == (0.25, 2 * 10**9, 7, 2 * 10**9)
    assert type(limits.threshold) is float and type(limits.max_size) is int and type(limits.chunk_cells) is int
    assert limits == ExportLimits(threshold=0.25, max_size=2 * 10**9, chunk_cells=7)
    default = ExportLimits()
    assert (default.threshold, default.max_size, default.chunk_cells) == (DEFAULT_EXPORT_THRESHOLD, None, None)
    with pytest.raises(dataclasses.FrozenInstanceError):
        limits.threshold = 0.0


#: Exports of the car park fixture (9 x 8 cells, 2 x 2 inputs, 3 DFA states), recorded with the
#: keywords ``threshold=``, ``max_size=`` and ``chunk_cells=`` before they became one ExportLimits:
#: (exporter, kernel, other arguments, limits, (states, choices, transitions, bytes, estimated bytes)).
RECORDED_EXPORTS = [
    ("prism", "tensor", {"flavour": "prism"}, ExportLimits(), (217, 865, 43333, 1404544, 1479510)),
    ("prism", "tensor", {"flavour": "storm"}, ExportLimits(threshold=0.0), (217, 865, 51133, 1661378, 1795843)),
    ("prism", "exact", {"flavour": "prism"}, ExportLimits(threshold=1e-12, chunk_cells=7),
     (217, 865, 38077, 1233832, 1300806)),
    ("prism", "tensor", {"flavour": "storm", "initial": [0, 5]}, ExportLimits(threshold=1e-6, max_size="2MB"),
     (217, 865, 24517, 786473, 838542)),
    ("imdp", "exact", {"flavour": "storm"}, ExportLimits(chunk_cells=17), (217, 865, 48769, 2804317, 2989062)),
    ("imdp", "exact", {"flavour": "prism", "initial": [0, 3]}, ExportLimits(threshold=1e-9, max_size=10**7),
     (217, 865, 37549, 2161485, 2521195)),
]


@pytest.mark.parametrize("which, kernel, kwargs, limits, recorded", RECORDED_EXPORTS)
def test_export_limits_give_the_exports_of_the_old_keywords(tmp_path, car_park, monkeypatch,
                                                           which, kernel, kwargs, limits, recorded):
    """The counts and sizes recorded with the keywords, and the chunks the bar is advanced by."""
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel=kernel)
    steps: list[int] = []

    class StepBar:
        def update(self, k):
            steps.append(k)

        def close(self):
            pass

    monkeypatch.setattr(_files, "progress_bar", lambda total, enabled, **_: StepBar())
    export = export_prism if which == "prism" else export_imdp
    out = export(ab, dfa, regions, tmp_path / "e", limits=limits, progress=True, **kwargs)
    assert (out.n_states, out.n_choices, out.n_transitions, out.n_bytes, out.estimated_bytes) == recorded
    k = limits.chunk_cells or ab.n_cells  # the 72 cells fit one default chunk
    chunks = [k] * (ab.n_cells // k) + ([ab.n_cells % k] if ab.n_cells % k else [])
    assert steps == 2 * chunks  # counted, then written, a chunk at a time


@pytest.mark.parametrize("which, estimate", [("prism", "1.4 MB (1493382 bytes)"), ("imdp", "2.9 MB (2989062 bytes)")])
def test_export_limits_refuse_the_size_the_old_keyword_refused(tmp_path, car_park, which, estimate):
    """The message recorded with ``max_size="10kB"``."""
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel="exact")
    export = export_prism if which == "prism" else export_imdp
    message = (f"export_{which} on 72 cells x 4 inputs x 3 DFA states would write an estimated {estimate}, above "
               "max_size = 0.0 MB (10000 bytes); nothing was written (raise max_size, coarsen the grid or raise the "
               "threshold)")
    with pytest.raises(ExportSizeError) as info:
        export(ab, dfa, regions, tmp_path / "e", limits=ExportLimits(max_size="10kB"))
    assert str(info.value) == message and not (tmp_path / "e").exists()


TINY_CASE = car_park_toml(
    name="tiny-car-park", x0=(-4.0, 4.0),
    grid='cells = [8, 8]\ninputs = [3, 3]\nkernel = "tensor"\neps = [0.6, 0.3]',
)


def test_cli_max_size(tmp_path, capsys):
    case = tmp_path / "tiny.toml"
    case.write_text(TINY_CASE, encoding="utf-8")
    assert main(["export", str(case), "--storm", str(tmp_path / "no"), "--max-size", "1KB"]) == EXIT_USER_ERROR
    err = capsys.readouterr().err.strip()
    assert err.startswith("stochsynth: error:") and "max_size" in err and "\n" not in err
    assert not (tmp_path / "no").exists()
    assert main(["export", str(case), "--prism", str(tmp_path / "yes"), "--max-size", "10MB"]) == 0
    header = (tmp_path / "yes" / "model.tra").read_text().splitlines()[0].split()
    assert int(header[0]) == 8 * 8 * 3 + 1
    assert main(["export", str(case), "--prism", str(tmp_path / "z"), "--max-size", "lots"]) == EXIT_USER_ERROR
    assert "max_size must be" in capsys.readouterr().err


def _written_probabilities(folder):
    """The probabilities of ``model.tra`` (PRISM flavour) into states other than the sink (the last state)."""
    lines = (folder / "model.tra").read_text().splitlines()
    sink = int(lines[0].split()[0]) - 1
    rows = [line.split() for line in lines[1:]]
    return np.array([float(p) for _, _, target, p in rows if int(target) != sink])


def test_export_case_takes_the_exporters_limits(tmp_path):
    """``export_case(limits=...)``: the threshold reaches the file, ``max_size`` refuses, a bad object
    is refused before anything else; the keyword ``max_size`` moved into ``ExportLimits``."""
    case = tmp_path / "tiny.toml"
    case.write_text(TINY_CASE, encoding="utf-8")
    tiny = load_case(case)
    export_case(tiny, prism=tmp_path / "default")
    export_case(tiny, prism=tmp_path / "coarse", limits=ExportLimits(threshold=0.05))
    default, coarse = _written_probabilities(tmp_path / "default"), _written_probabilities(tmp_path / "coarse")
    assert default.min() <= 0.05 < coarse.min() and coarse.size < default.size
    assert np.array_equal(np.sort(coarse), np.sort(default[default > 0.05]))
    with pytest.raises(ExportSizeError, match=r"above max_size = 0\.0 MB \(1000 bytes\)"):
        export_case(tiny, storm=tmp_path / "no", limits=ExportLimits(max_size="1KB"))
    assert not (tmp_path / "no").exists()
    no_grid = dataclasses.replace(tiny, grid=None)
    with pytest.raises(InvalidValueError, match="^limits must be an ExportLimits, got str$"):
        export_case(no_grid, prism=tmp_path / "bad", limits="2GB")
    parameters = inspect.signature(export_case).parameters
    assert parameters["limits"].kind is inspect.Parameter.KEYWORD_ONLY and "max_size" not in parameters


def test_disk_space_is_checked(tmp_path, car_park, monkeypatch):
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U)

    class Usage:
        free = 1000

    monkeypatch.setattr(_files.shutil, "disk_usage", lambda path: Usage)
    with pytest.raises(ExportSizeError, match=r"only 0.0 MB are free on the disk"):
        export_prism(ab, dfa, regions, tmp_path / "d")
    assert not (tmp_path / "d").exists()


def test_row_sums_bound_helpers():
    """Directed bounds of float sums and of 1 - s, against exact rational arithmetic."""
    rng = np.random.default_rng(5)
    for n in (1, 10, 1000):
        x = rng.uniform(0, 1.0 / n, (50, n))
        total = x.sum(axis=1)
        up = _rounding.sum_up(total, np.full(50, n))
        down = _rounding.sum_down(total, np.full(50, n))
        for a, b, row in zip(down, up, x):
            exact = sum(Fraction(float(v)) for v in row)
            assert Fraction(float(a)) <= exact <= Fraction(float(b))
            assert Fraction(float(_rounding.one_minus_down(np.array([b]))[0])) <= 1 - exact
            assert Fraction(float(_rounding.one_minus_up(np.array([a]))[0])) >= 1 - exact


def test_the_export_bar_counts_every_cell_twice_and_the_files_are_the_same(tmp_path, car_park, monkeypatch):
    """Counted once, written once: the bar's total (2 N, fixed before the work) is met exactly, with
    several chunks, and the files equal those of an export without a bar."""
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel="exact")
    plain = export_prism(ab, dfa, regions, tmp_path / "plain", limits=ExportLimits(chunk_cells=7), progress=False)

    bars = record_progress_bars(monkeypatch, _files)  # the export bar of both writers
    shown = export_prism(ab, dfa, regions, tmp_path / "shown", limits=ExportLimits(chunk_cells=7), progress=True)
    assert len(bars) == 1 and bars[0].total == bars[0].n == 2 * ab.n_cells and bars[0].closed
    for name in ("tra", "lab", "sta"):
        assert getattr(shown, name).read_bytes() == getattr(plain, name).read_bytes()
