"""``usvf analyze``: metrics, figures and a self-contained HTML report of a recorded run, from its bag alone.

The bag is decoded with :func:`usv_tools.rundecode.decode_run` (the reader ``usvf run`` uses; it
streams the bag, so memory does not grow with the bag's size but only with the decoded record) and the
metrics come from :func:`usv_tools.metrics.compute_metrics`: one implementation, so
``DIR/metrics.json`` has the keys and numbers of the run's own ``metrics.json``. The two keys a bag
cannot know (``wall_time_s``, ``real_time_factor``) are taken from the run's ``run.json`` when the
bag sits in a run directory, else they are ``null``.

Outputs (built in a temporary directory beside ``DIR``, renamed to ``DIR`` at the end, so ``DIR``
appears complete or not at all):

* ``metrics.json``, ``timeseries.npz``, ``figures/``, ``scenario.yaml`` -- the run's results, by
  :func:`usv_tools.results.write_results` (the writer of ``usvf sim`` and ``usvf run``);
* ``analysis.json`` -- what was read: bag files, steps recovered vs expected, losses, topic counts;
* ``report.html``   -- one page, no network: inline CSS, figures as base64 data URIs, no JS.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from usv_core import protocol as proto
from usv_core.atomic import write_text

from .bag import BagLoss, BagReader
from .bagpath import MCAP_MAGIC, NotABagError, resolve_bag, run_dir_of
from .report import write_report
from .results import write_results
from .rundecode import decode_run


class NotARunBagError(ValueError):
    """A readable MCAP bag that holds no run of this system (no scenario, no complete first step)."""


# ---- atomic output directory --------------------------------------------------------------------
@contextlib.contextmanager
def atomic_dir(out: Path, *, force: bool = False) -> Iterator[Path]:
    """Yield a fresh temporary directory beside ``out``; on success it becomes ``out``, else it is removed.

    ``out`` must not exist or be empty unless ``force``, in which case the old ``out`` is swapped
    out after the new one is complete (then deleted). Raises FileExistsError up front.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise FileExistsError(f"{out} exists and is not empty (use --force to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o755)  # mkdtemp creates 0700
        if out.is_dir() and any(out.iterdir()):
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
            os.replace(out, old)  # rename onto the empty directory just made
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)  # onto a missing or empty directory
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# ---- what was read ------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class TopicCount:
    """One topic of the bag: type, messages per metadata.yaml (None: no metadata) and readable."""

    name: str
    type: str
    recorded: int | None
    readable: int | None  #: None when not counted (intact bag: equals ``recorded``)


@dataclass(frozen=True, kw_only=True)
class BagSummary:
    """What ``usvf analyze`` read: files, completeness, losses and topics."""

    bag: Path
    files: tuple[Path, ...]
    has_metadata: bool
    closed: bool  #: closed by its writer (every file with footer and summary, and metadata.yaml)
    steps_recovered: int  #: complete control steps K of the decoded record
    steps_expected: int  #: the DONE event's k, else the scenario's K
    truncated: bool
    done: bool
    lost: tuple[BagLoss, ...]
    topics: tuple[TopicCount, ...]
    run_dir: Path | None

    @property
    def intact(self) -> bool:
        """Nothing lost, every step present, DONE seen and the bag closed (metadata.yaml there)."""
        return not self.lost and not self.truncated and self.done and self.has_metadata and self.closed

    def to_json(self) -> dict[str, Any]:
        """JSON-serialisable form (analysis.json)."""
        return {
            "bag": str(self.bag), "files": [str(f) for f in self.files],
            "metadata_yaml": self.has_metadata, "closed": self.closed, "steps_recovered": self.steps_recovered,
            "steps_expected": self.steps_expected, "truncated": self.truncated,
            "done_event": self.done, "intact": self.intact,
            "lost": [{"file": str(x.file), "offset": x.offset, "bytes_unread": x.bytes_unread,
                      "messages_recovered": x.messages_recovered, "reason": x.reason, "text": str(x)}
                     for x in self.lost],
            "topics": [{"name": t.name, "type": t.type, "recorded": t.recorded, "readable": t.readable}
                       for t in self.topics],
            "run_dir": None if self.run_dir is None else str(self.run_dir),
        }


def _topic_counts(reader: BagReader, *, count: bool) -> tuple[TopicCount, ...]:
    """Topics with metadata.yaml counts, and the readable counts when ``count`` (one scan)."""
    recorded: dict[str, int] = {}
    if reader.metadata is not None:
        for t in reader.metadata.get("topics_with_message_count") or []:
            with contextlib.suppress(KeyError, TypeError, ValueError):
                recorded[str(t["topic_metadata"]["name"])] = int(t["message_count"])
    readable: dict[str, int] = {}
    topics = reader.topics()
    if count:
        readable = {name: 0 for name in topics}
        for topic, _, _, _ in reader.messages():
            readable[topic] = readable.get(topic, 0) + 1
    return tuple(TopicCount(name=n, type=ty, recorded=recorded.get(n) if reader.metadata is not None else None,
                            readable=readable.get(n) if count else None)
                 for n, ty in sorted(topics.items()))


# ---- analyze ------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class AnalysisResult:
    """Outputs of one ``usvf analyze``."""

    out: Path
    metrics: dict
    summary: BagSummary
    figures: tuple[Path, ...]
    report: Path


def decode(bag_path: Path | str) -> tuple[Any, Any, BagSummary]:
    """(RunRecord, Scenario, BagSummary) of a bag; raises NotABagError / NotARunBagError.

    A torn bag (killed recorder) is read to its last complete chunk; ``BagSummary.closed`` is False.
    """
    bag = resolve_bag(bag_path)
    reader = BagReader(bag)
    try:
        run = decode_run(bag, reader=reader)
    except LookupError as exc:
        raise NotARunBagError(f"{bag_path}: an MCAP bag, but no run of usv-formation in it "
                              f"(no {proto.SCENARIO} message: the plant published nothing)") from exc
    except ValueError as exc:
        raise NotARunBagError(f"{bag_path}: no run can be decoded ({exc})") from exc
    incomplete = bool(run.lost or run.truncated or reader.metadata is None or not reader.closed)
    summary = BagSummary(
        bag=bag, files=tuple(reader.files), has_metadata=reader.metadata is not None, closed=reader.closed,
        steps_recovered=run.k_last, steps_expected=run.k_target, truncated=run.truncated, done=run.done,
        lost=tuple(run.lost), topics=_topic_counts(reader, count=incomplete), run_dir=run_dir_of(bag))
    return run.record, run.scenario, summary


def run_timing(summary: BagSummary) -> tuple[float | None, float | None]:
    """(wall_time_s, real_time_factor) of the run from its run.json; (None, None) outside a run directory."""
    wall = rtf = None
    if summary.run_dir is not None:
        with contextlib.suppress(OSError, ValueError, TypeError):
            info = json.loads((summary.run_dir / "run.json").read_text(encoding="utf-8"))
            wall, rtf = info.get("wall_steps_s"), info.get("real_time_factor")
    return wall, rtf


def analyze(bag: Path | str, out: Path | str, *, force: bool = False, figures: bool = True) -> AnalysisResult:
    """Decode ``bag`` and write the run's results (usv_tools.results: metrics.json, timeseries.npz,
    figures/, scenario.yaml), analysis.json and report.html to ``out``.

    Input errors (no bag, no run in it, ``out`` not empty) raise before anything is written.
    """
    out = Path(out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not force)):
        raise FileExistsError(f"{out} exists and is not empty (use --force to replace it)")
    rec, sc, summary = decode(bag)
    wall, rtf = run_timing(summary)
    with atomic_dir(out, force=force) as tmp:
        res = write_results(tmp, rec, sc, wall_time_s=wall, real_time_factor=rtf, figures=figures)
        write_text(tmp / "analysis.json", json.dumps(summary.to_json(), indent=2, allow_nan=False) + "\n")
        write_report(tmp / "report.html", metrics=res.metrics, scenario=sc, summary=summary, figures=res.figures)
    return AnalysisResult(out=out, metrics=res.metrics, summary=summary,
                          figures=tuple(out / "figures" / f.name for f in res.figures), report=out / "report.html")


__all__ = ["AnalysisResult", "BagSummary", "MCAP_MAGIC", "NotABagError", "NotARunBagError", "TopicCount",
           "analyze", "atomic_dir", "decode", "resolve_bag", "run_dir_of", "run_timing"]
