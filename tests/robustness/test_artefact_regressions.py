"""Regression tests of the artefact and CSV defects the corruption harness found (issue 12):
each damaged file through the console entry point in process, one ``error:`` line and
exit 3 (never a traceback, an exit 5, or a silently different result); files the docs say
are read transparently are read."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from lmaps.errors import FormatError
from lmaps.formats._hdf5 import open_h5
from tests.robustness.artefacts import mutate_h5
from tests.robustness.harness import run_lmaps, session_arrays
from tests.robustness.test_reader_regressions import one_error

pytestmark = pytest.mark.slow  # over a second of the default run: kept for -m slow (CI runs both)


def damaged(artefacts: dict[str, str], base: str, mutation: str, tmp_path: Path) -> str:
    src = Path(artefacts[base])
    dst = tmp_path / src.name
    mutate_h5(src, dst, mutation)
    return str(dst)


def test_float_time_stamps_in_a_session_are_refused_not_cut(artefacts: dict[str, str], tmp_path: Path) -> None:
    """pose/t_ns stored as floats: they were cast to int64 silently (build wrote a map from
    shifted times, compliance apply a session with other time stamps)."""
    bad = damaged(artefacts, "session", "dtype:pose/t_ns:float", tmp_path)
    one_error(run_lmaps("compliance", "apply", bad, "-c", artefacts["compliance"], "-o", str(tmp_path / "s.h5")),
              3, "/pose/t_ns' holds float64 values; expected integers")
    assert not (tmp_path / "s.h5").exists()


def test_session_audio_without_start_time_is_refused(artefacts: dict[str, str], tmp_path: Path) -> None:
    """audio@t0_ns missing: the audio was placed at the clock's 0 (a silently wrong timeline)."""
    bad = damaged(artefacts, "session", "delattr:audio@t0_ns", tmp_path)
    one_error(run_lmaps("classify", "audio", "apply", artefacts["model-audio"], bad, "-o", str(tmp_path / "t.h5")),
              3, "lacks the attribute 't0_ns'")


@pytest.mark.parametrize("mutation", ["shape:bayes/priors:add", "shape:bayes/means:drop", "shape:bayes/cov:short",
                                      "shape:bayes/cov:drop", "delattr:/@names"])
def test_force_model_of_wrong_shapes_is_one_error(mutation: str, artefacts: dict[str, str], tmp_path: Path) -> None:
    """Tracebacks (ValueError broadcasting, IndexError) or exit 5 ('covariance is singular')."""
    bad = damaged(artefacts, "model-force", mutation, tmp_path)
    one_error(run_lmaps("classify", "force", "apply", bad, artefacts["session"], "-o", str(tmp_path / "t.h5")), 3)


def test_force_model_with_wrong_priors_shape_was_not_silent(artefacts: dict[str, str], tmp_path: Path) -> None:
    """priors (K,) -> () broadcast to every class: a different timeline, exit 0."""
    bad = damaged(artefacts, "model-force", "shape:bayes/priors:drop", tmp_path)
    one_error(run_lmaps("classify", "force", "eval", bad, artefacts["session"], "--labels", artefacts["truth"]),
              3, "/bayes/priors' has shape (); expected (4,)")


def test_audio_model_without_names_is_one_error(artefacts: dict[str, str], tmp_path: Path) -> None:
    """IndexError traceback: the names default was an empty list."""
    bad = damaged(artefacts, "model-audio", "delattr:/@names", tmp_path)
    one_error(run_lmaps("classify", "audio", "apply", bad, artefacts["session"], "-o", str(tmp_path / "t.h5")),
              3, "lacks the attribute 'names'")


@pytest.mark.parametrize("mutation", ["shape:pivot/tip_offset_mm:add", "shape:pivot/blueprint_mm:short",
                                      "shape:pivot/covariance_mm2:drop", "shape:pivot/used:short",
                                      "shape:pivot/residuals_mm:drop"])
def test_tool_file_of_wrong_shapes_is_one_error(mutation: str, artefacts: dict[str, str], tmp_path: Path) -> None:
    bad = damaged(artefacts, "tool", mutation, tmp_path)
    one_error(run_lmaps("calibrate", "show", bad), 3, "tool file")


def test_tool_file_used_flags_of_one_dimension_less_were_not_silent(artefacts: dict[str, str],
                                                                    tmp_path: Path) -> None:
    """pivot/used (N,) -> (): 'poses used' printed from a scalar, exit 0."""
    bad = damaged(artefacts, "tool", "shape:pivot/used:drop", tmp_path)
    one_error(run_lmaps("calibrate", "show", bad, "--json"), 3, "/pivot/used' has shape ()")


@pytest.mark.parametrize("mutation", ["dtype:fit/approaches/contact_t_ns:float", "shape:fit/approach:short",
                                      "delattr:/@model"])
def test_compliance_file_damage_is_not_shown_as_valid(mutation: str, artefacts: dict[str, str],
                                                      tmp_path: Path) -> None:
    """compliance show printed a fit from float time stamps, a short approach index, or the
    model 'full' for a file without its model attribute."""
    bad = damaged(artefacts, "compliance", mutation, tmp_path)
    one_error(run_lmaps("compliance", "show", bad, "--json"), 3, "compliance")


def test_h5py_error_inside_a_read_is_one_format_error(artefacts: dict[str, str]) -> None:
    """A damaged object header fails when a reader looks a link up ('Unable to synchronously
    check link existence', a RuntimeError traceback in build, calibrate show, compliance
    estimate): open_h5's with block turns it into a FormatError naming the file."""
    with pytest.raises(FormatError, match=r"tool.h5: damaged HDF5 file \(Unable to synchronously"), \
            open_h5(artefacts["tool"]):
        raise RuntimeError("Unable to synchronously check link existence (ran off the end of the image buffer)")
    with pytest.raises(ValueError, match="not ours"), open_h5(artefacts["tool"]):
        raise ValueError("not ours")


def test_damaged_provenance_json_is_one_error(artefacts: dict[str, str], tmp_path: Path) -> None:
    """A flipped byte in the 'inputs' JSON: json.decoder.JSONDecodeError traceback."""
    bad = tmp_path / "m.h5"
    shutil.copy(artefacts["model-force"], bad)
    with h5py.File(bad, "r+") as f:
        f.attrs["inputs"] = '[{"path": "s.h5", "sha256": ]'
    one_error(run_lmaps("classify", "force", "apply", str(bad), artefacts["session"], "-o", str(tmp_path / "t.h5")),
              3, "damaged provenance")


# -- CSV -------------------------------------------------------------------------------------

INTERVALS = "t_start,t_end,label\n1700000000.0,1700000002.3,air\n1700000002.3,1700000005.5,bone\n"


def test_intervals_csv_with_a_bom_is_read(artefacts: dict[str, str], tmp_path: Path) -> None:
    """Refused with "header ['\\ufefft_start', ...] lacks t_start" (the BOM a spreadsheet writes)."""
    plain, bom = tmp_path / "a.csv", tmp_path / "b.csv"
    plain.write_text(INTERVALS)
    bom.write_bytes(b"\xef\xbb\xbf" + INTERVALS.encode())
    a = run_lmaps("classify", "force", "eval", artefacts["model-force"], artefacts["session"], "--labels", str(plain),
                  "--json")
    b = run_lmaps("classify", "force", "eval", artefacts["model-force"], artefacts["session"], "--labels", str(bom),
                  "--json")
    assert a.code == 0 and b.code == 0, b.stderr
    assert a.stdout.replace("a.csv", "b.csv") == b.stdout


@pytest.mark.parametrize(("text", "why"), [
    (INTERVALS.replace("2.3,air", "2,3,air"), "line 2 has 4 cells, the header 3 (a decimal comma?"),
    ("t_start,t_end,label\n", "no interval below the header"),
    (INTERVALS.replace("bone\n", "bone,7\n"), "line 3 has 4 cells"),
])
def test_intervals_csv_cell_counts_and_empty_tables_are_refused(text: str, why: str, artefacts: dict[str, str],
                                                                tmp_path: Path) -> None:
    """A cell too many was accepted (the label column shifted); a header-only file gave exit 5."""
    labels = tmp_path / "iv.csv"
    labels.write_text(text)
    one_error(run_lmaps("classify", "force", "train", artefacts["session"], "--labels", str(labels), "-o",
                        str(tmp_path / "m.h5")), 3, why)
    assert not (tmp_path / "m.h5").exists()


def test_force_csv_with_a_repeated_torque_name_is_refused(tmp_path: Path) -> None:
    """'tx,tx,tz': read as 'no torque columns (tx, ty, tz); torque set to zero', exit 0."""
    f = tmp_path / "f.csv"
    f.write_text("t,fx,fy,fz,tx,tx,tz\n0,1,2,3,0.1,0.2,0.3\n0.01,1,2,3,0.1,0.2,0.3\n")
    one_error(run_lmaps("ingest", str(f), "-o", str(tmp_path / "s.h5")), 3, "'tx' appears 2 times")
    one_error(run_lmaps("inspect", str(f)), 3, "'tx' appears 2 times")
    f.write_text("t,fx,fy,fz,tx,tz\n0,1,2,3,0.1,0.3\n")
    one_error(run_lmaps("ingest", str(f), "-o", str(tmp_path / "s.h5")), 3, "torque columns incomplete: no ty")


def test_force_csv_with_trailing_delimiters_reads_as_without(tmp_path: Path) -> None:
    """inspect's note listed an empty last column name ('t, fx, ..., tz, ')."""
    text = "t,fx,fy,fz,tx,ty,tz\n0,1,2,3,0.1,0.2,0.3\n0.01,1,2,3,0.1,0.2,0.3\n"
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text(text)
    b.write_text("".join(line + ",\n" for line in text.splitlines()))
    ra, rb = run_lmaps("inspect", "--json", str(a)), run_lmaps("inspect", "--json", str(b))
    assert rb.code == 0 and ra.stdout.replace("a.csv", "b.csv") == rb.stdout
    for p in (a, b):
        assert run_lmaps("ingest", str(p), "-o", str(p.with_suffix(".h5")), "--quiet").code == 0
    sa, sb = session_arrays(a.with_suffix(".h5")), session_arrays(b.with_suffix(".h5"))
    assert sa.keys() == sb.keys() and all(np.array_equal(sa[k], sb[k]) for k in sa)


# -- defects of formats/map_file.py: label table and insertion report read unchecked ----------

@pytest.mark.parametrize("mutation", ["shape:labels/ranks:drop", "shape:labels/ranks:add"])
def test_map_with_label_ranks_of_wrong_shape_is_one_error(mutation: str, artefacts: dict[str, str],
                                                          tmp_path: Path) -> None:
    """TypeError traceback ('numpy.int64' object is not iterable; only 0-dimensional arrays
    can be converted to Python scalars) in map info/query/view, score, build --grid-from."""
    bad = damaged(artefacts, "map", mutation, tmp_path)
    one_error(run_lmaps("map", "info", bad, "--json"), 3)
    (tmp_path / "t").mkdir()
    bad = damaged(artefacts, "truth", mutation, tmp_path / "t")
    one_error(run_lmaps("score", artefacts["map"], "--truth", bad, "--json"), 3)


@pytest.mark.parametrize("mutation", ["dtype:labels/names:int", "shape:labels/names:add"])
def test_map_with_label_names_not_text_is_one_error(mutation: str, artefacts: dict[str, str],
                                                    tmp_path: Path) -> None:
    """Integer names (or a 2-D table) printed as the map's labels, exit 0."""
    bad = damaged(artefacts, "map", mutation, tmp_path)
    one_error(run_lmaps("map", "info", bad, "--json"), 3)


def test_map_without_a_report_count_is_one_error(artefacts: dict[str, str], tmp_path: Path) -> None:
    """A removed /report attribute is printed as 0 by map info, exit 0."""
    bad = damaged(artefacts, "map", "delattr:report@entries", tmp_path)
    one_error(run_lmaps("map", "info", bad, "--json"), 3)
