"""``usvf analyze``: metrics, figures and a self-contained HTML report of a recorded run, from its bag alone.

The bag is decoded with :func:`usv_sim.bag.decode_run` (the reader ``usvf run`` uses) and the
metrics come from :func:`usv_sim.metrics.compute_metrics`: one implementation, so
``DIR/metrics.json`` has the keys and numbers of the run's own ``metrics.json``. The two keys a bag
cannot know (``wall_time_s``, ``real_time_factor``) are taken from the run's ``run.json`` when the
bag sits in a run directory, else they are ``null``.

Outputs (built in a temporary directory beside ``DIR``, renamed to ``DIR`` at the end, so ``DIR``
appears complete or not at all):

* ``metrics.json``  -- compute_metrics of the decoded record (+ wall_time_s, real_time_factor);
* ``figures/``      -- :func:`usv_sim.figures.write_figures`;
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

#: First bytes of every MCAP file.
MCAP_MAGIC = b"\x89MCAP0\r\n"


class NotABagError(ValueError):
    """The path is no rosbag2 MCAP bag (no .mcap file, or a file without the MCAP magic)."""


class NotARunBagError(ValueError):
    """A readable MCAP bag that holds no run of this system (no scenario, no complete first step)."""


# ---- inputs -------------------------------------------------------------------------------------
def resolve_bag(path: Path | str) -> Path:
    """The bag of ``path``: a bag directory, a ``.mcap`` file, or a run directory holding ``bag/``.

    Raises FileNotFoundError when nothing is there and :class:`NotABagError` when it is no bag.
    Only the first bytes of the files are read.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{path}: no such file or directory")
    if p.is_dir():
        if (p / "bag").is_dir():
            p = p / "bag"
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise NotABagError(f"{path}: no .mcap file (want a bag directory, a .mcap file "
                               "or a run directory with bag/)")
        for f in files:
            _check_magic(f)
        return p
    _check_magic(p)
    return p


def _check_magic(f: Path) -> None:
    try:
        with f.open("rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise NotABagError(f"{f}: unreadable ({exc})") from exc
    if head != MCAP_MAGIC:
        what = "empty" if not head else f"starts with {head[:8]!r}"
        raise NotABagError(f"{f}: not an MCAP file ({what}, not the MCAP magic)")


def run_dir_of(bag: Path) -> Path | None:
    """The run directory of a bag (``RUN/bag`` with ``RUN/run.json``), else None."""
    d = bag if bag.is_dir() else bag.parent
    parent = d.parent
    return parent if d.name == "bag" and (parent / "run.json").is_file() else None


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
    steps_recovered: int  #: complete control steps K of the decoded record
    steps_expected: int  #: the DONE event's k, else the scenario's K
    truncated: bool
    done: bool
    lost: tuple[Any, ...]  #: usv_sim.bag.BagLoss entries
    topics: tuple[TopicCount, ...]
    run_dir: Path | None

    @property
    def intact(self) -> bool:
        """Nothing lost, every step present, DONE seen and metadata.yaml there."""
        return not self.lost and not self.truncated and self.done and self.has_metadata

    def to_json(self) -> dict[str, Any]:
        """JSON-serialisable form (analysis.json)."""
        return {
            "bag": str(self.bag), "files": [str(f) for f in self.files],
            "metadata_yaml": self.has_metadata, "steps_recovered": self.steps_recovered,
            "steps_expected": self.steps_expected, "truncated": self.truncated,
            "done_event": self.done, "intact": self.intact,
            "lost": [{"file": str(x.file), "offset": x.offset, "bytes_unread": x.bytes_unread,
                      "messages_recovered": x.messages_recovered, "reason": x.reason, "text": str(x)}
                     for x in self.lost],
            "topics": [{"name": t.name, "type": t.type, "recorded": t.recorded, "readable": t.readable}
                       for t in self.topics],
            "run_dir": None if self.run_dir is None else str(self.run_dir),
        }


def _topic_counts(reader: Any, *, count: bool) -> tuple[TopicCount, ...]:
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
    """(RunRecord, Scenario, BagSummary) of a bag; raises NotABagError / NotARunBagError."""
    from . import bag as bagmod

    bag = resolve_bag(bag_path)
    try:
        run = bagmod.decode_run(bag)
    except LookupError as exc:
        raise NotARunBagError(f"{bag_path}: an MCAP bag, but no run of usv-formation in it "
                              f"(no {bagmod.SCENARIO_TOPIC} message: the plant published nothing)") from exc
    except ValueError as exc:
        raise NotARunBagError(f"{bag_path}: no run can be decoded ({exc})") from exc
    reader = bagmod.BagReader(bag)
    incomplete = bool(run.lost or run.truncated or reader.metadata is None)
    summary = BagSummary(
        bag=bag, files=tuple(reader.files), has_metadata=reader.metadata is not None,
        steps_recovered=run.k_last, steps_expected=run.k_target, truncated=run.truncated, done=run.done,
        lost=tuple(run.lost), topics=_topic_counts(reader, count=incomplete), run_dir=run_dir_of(bag))
    return run.record, run.scenario, summary


def run_metrics(rec: Any, sc: Any, summary: BagSummary) -> dict:
    """compute_metrics of the record, plus the run's wall time and real-time factor from run.json."""
    from .metrics import MetricsConfig, compute_metrics

    metrics = compute_metrics(rec, MetricsConfig.from_scenario(sc))
    wall = rtf = None
    if summary.run_dir is not None:
        with contextlib.suppress(OSError, ValueError, TypeError):
            info = json.loads((summary.run_dir / "run.json").read_text(encoding="utf-8"))
            wall, rtf = info.get("wall_steps_s"), info.get("real_time_factor")
    metrics["wall_time_s"] = wall
    metrics["real_time_factor"] = rtf
    return metrics


def analyze(bag: Path | str, out: Path | str, *, force: bool = False, figures: bool = True) -> AnalysisResult:
    """Decode ``bag`` and write metrics.json, figures/, analysis.json and report.html to ``out``.

    Input errors (no bag, no run in it, ``out`` not empty) raise before anything is written.
    """
    from .atomic import write_text
    from .figures import write_figures
    from .metrics import MetricsConfig, write_metrics
    from .report import write_report

    out = Path(out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not force)):
        raise FileExistsError(f"{out} exists and is not empty (use --force to replace it)")
    rec, sc, summary = decode(bag)
    metrics = run_metrics(rec, sc, summary)
    with atomic_dir(out, force=force) as tmp:
        write_metrics(metrics, tmp / "metrics.json")
        write_text(tmp / "analysis.json", json.dumps(summary.to_json(), indent=2, allow_nan=False) + "\n")
        figs = tuple(write_figures(rec, MetricsConfig.from_scenario(sc), tmp / "figures")) if figures else ()
        write_report(tmp / "report.html", metrics=metrics, scenario=sc, summary=summary, figures=figs)
    return AnalysisResult(out=out, metrics=metrics, summary=summary,
                          figures=tuple(out / "figures" / f.name for f in figs), report=out / "report.html")


__all__ = ["AnalysisResult", "BagSummary", "MCAP_MAGIC", "NotABagError", "NotARunBagError", "TopicCount",
           "analyze", "atomic_dir", "decode", "resolve_bag", "run_dir_of", "run_metrics"]
