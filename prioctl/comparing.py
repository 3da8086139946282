"""``compare``: is my new law better than my old one?

Every controller is played on the same episodes (one seed, one level, one cap: episode k
is the same throw, ball and camera noise for each), and each pair is compared **paired**
(:func:`prioctl.stats.paired`): the mean of the per-episode differences with its bootstrap
interval, the sign-flip permutation test, Holm's correction over every pair, and a verdict
per pair — better, worse, or no difference detected with the smallest difference the
episodes could have detected.  Saved ``eval --json`` results take part without being played
again; results of other episodes are refused in one line naming what differs.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from prioctl.environment import environment
from prioctl.errors import PrioctlError
from prioctl.stats import (
    EpisodeSet,
    Friedman,
    HitsSummary,
    NotPairedError,
    Paired,
    check_paired,
    compare_all,
    friedman,
    summarize,
)

if TYPE_CHECKING:
    from prioctl.evaluation import Executor


EPISODES = 40
"""Episodes per controller by default."""


class CompareError(PrioctlError):
    """A comparison that cannot run as asked."""


@dataclass
class Result:
    """One controller's per-episode hits and what they were played on."""

    name: str
    hits: list[int]
    episodes: EpisodeSet
    source: str = "played"  # "played", or the eval --json file it was read from

    def summary(self) -> HitsSummary:
        return summarize(self.hits, self.episodes.cap)


@dataclass
class Comparison:
    """What :func:`compare` found.

    Attributes:
        results: every controller's hits, in the order given.
        pairs: every pair (a, b), a given before b, Holm-corrected as one family.
        friedman: the Friedman test over the episodes (three or more controllers).
    """

    results: list[Result]
    pairs: list[Paired]
    friedman: Friedman | None = None
    environment: dict[str, str] = field(default_factory=environment)

    def lines(self) -> list[str]:
        e = self.results[0].episodes
        out = [
            f"{len(self.results)} controllers on the same {len(e.episodes)} episodes "
            f"(level {e.level}, seed {e.seed}, cap {e.cap}); paired differences, 95 % "
            "bootstrap intervals, sign-flip permutation tests, Holm-corrected over "
            f"{len(self.pairs)} pair(s), at 5 %:"
        ]
        width = max(len(r.name) for r in self.results)
        for r in self.results:
            s = r.summary()
            lo, hi = s.ci95
            out.append(
                f"  {r.name:<{width}}  {s.mean:6.2f} hits [{lo:.1f}, {hi:.1f}]  miss rate "
                f"{s.miss_rate:.3f} per hit, {s.at_cap}/{s.n} at the cap"
                + ("" if r.source == "played" else f"  (from {r.source})")
            )
        if self.friedman is not None:
            ranks = ", ".join(f"{k} {v:.2f}" for k, v in self.friedman.mean_ranks.items())
            out.append(
                f"Friedman over the episodes: p {self.friedman.p_value:.3g}; mean ranks {ranks}"
            )
        out += [p.line() for p in self.pairs]
        return out

    def to_dict(self) -> dict[str, Any]:
        e = self.results[0].episodes
        return {
            "level": e.level,
            "seed": e.seed,
            "cap": e.cap,
            "preset_sha256": e.preset,
            "episodes": list(e.episodes),
            "controllers": [
                {"name": r.name, "source": r.source, "hits": r.hits, **r.summary().to_dict()}
                for r in self.results
            ],
            "pairs": [p.to_dict() for p in self.pairs],
            "friedman": None if self.friedman is None else self.friedman.to_dict(),
            "environment": self.environment,
        }


def read_result(path: str | os.PathLike[str]) -> Result:
    """A saved ``prioctl eval --json`` result (one JSON object)."""
    p = Path(path)
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CompareError(f"{p}: not a readable eval --json result ({msg})") from None
    if not isinstance(d, dict) or not isinstance(d.get("hits"), list):
        raise CompareError(f"{p}: not an eval --json result (no list of hits)")
    raw = d["hits"]
    if not raw or not all(isinstance(h, int) and not isinstance(h, bool) for h in raw):
        raise CompareError(f"{p}: hits must be a non-empty list of whole numbers")
    hits = [int(h) for h in raw]
    try:
        eps = EpisodeSet.of(d)
    except NotPairedError as exc:
        raise CompareError(f"{p}: {exc}") from None
    bad = next((k for k, h in enumerate(hits) if not 0 <= h <= eps.cap), None)
    if bad is not None:
        raise CompareError(
            f"{p}: episode {bad} has {hits[bad]} hits, outside 0…{eps.cap} (the cap)"
        )
    return Result(str(d.get("controller") or p.name), hits, eps, source=str(p))


def _is_saved(item: str) -> bool:
    """A saved ``eval --json`` result: a ``.json`` file, or any file that starts as JSON."""
    if item.lower().endswith(".json"):
        return True
    try:
        with open(item, "rb") as fh:
            return fh.read(64).lstrip().startswith(b"{")
    except OSError:
        return False


def _unique(names: list[str]) -> list[str]:
    out: list[str] = []
    for n in names:
        base, k = n, 2
        while n in out:
            n = f"{base} ({k})"
            k += 1
        out.append(n)
    return out


def compare(
    controllers: Sequence[str | os.PathLike[str]],
    *,
    oracle: bool = False,
    level: str | None = None,
    episodes: int | None = None,
    seed: int | None = None,
    cap: int | None = None,
    preset: str | os.PathLike[str] | None = None,
    jobs: int = 1,
    executor: Executor | None = None,
    progress: bool | None = None,
) -> Comparison:
    """Play every controller on the same episodes and compare each pair, paired.

    Args:
        controllers: law files (``.h5``) to play, and saved ``eval --json`` results
            (``.json``) to take as they are; those must have been played on the episodes
            the laws are played on here (same seed, level, cap, preset, episodes), else
            :class:`~prioctl.stats.NotPairedError` names what differs.
        oracle: add the analytic teacher as a controller (last).
        level: as for :func:`prioctl.evaluate`; where left out, a saved result's (the
            first's), else the preset's default level.
        episodes: as for :func:`prioctl.evaluate`; where left out, a saved result's, else
            :data:`EPISODES`.
        seed: as for :func:`prioctl.evaluate`; where left out, a saved result's, else 0.
        cap: as for :func:`prioctl.evaluate`; where left out, a saved result's, else the
            preset's.
        preset: as for :func:`prioctl.evaluate`.
        jobs: as for :func:`prioctl.evaluate`.
        executor: as for :func:`prioctl.evaluate`.
        progress: as for :func:`prioctl.evaluate`.

    Returns:
        a :class:`Comparison`: every pair a − b (a given first), Holm-corrected, with a
        verdict; the Friedman test with three or more controllers.
    """
    from prioctl.evaluation import evaluate

    items = [str(c) for c in controllers]
    if len(items) + int(oracle) < 2:
        raise CompareError("compare needs two controllers or more (laws, eval --json, --oracle)")
    saved = {i: read_result(i) for i in items if _is_saved(i)}
    kept = list(saved.values())
    for r in kept[1:]:  # before anything is played
        check_paired(kept[0].episodes, r.episodes, (kept[0].name, r.name))
    first = 0
    if saved:  # play the laws on the saved results' episodes unless told otherwise
        ref = next(iter(saved.values())).episodes
        asked = {"level": level, "seed": seed, "cap": cap, "episodes": episodes}
        have = {"level": ref.level, "seed": ref.seed, "cap": ref.cap, "episodes": len(ref.episodes)}
        wrong = [f"--{k} {v} (the saved results': {have[k]})" for k, v in asked.items()
                 if v is not None and v != have[k]]  # fmt: skip
        if wrong:
            raise NotPairedError(
                f"{', '.join(wrong)}: saved results are compared on their own episodes; "
                "leave the option out, or evaluate them again with it"
            )
        level = ref.level if level is None else level
        cap = ref.cap if cap is None else cap
        seed = ref.seed if seed is None else seed
        episodes = len(ref.episodes) if episodes is None else episodes
        first = ref.episodes[0] if ref.episodes else 0
    opts: dict[str, Any] = {
        "episodes": EPISODES if episodes is None else episodes,
        "seed": 0 if seed is None else seed,
        "cap": cap,
        "level": level,
        "preset": preset,
        "jobs": jobs,
        "executor": executor,
        "progress": progress,
        "first_episode": first,
    }
    results: list[Result] = []
    for item in items:
        if item in saved:  # a copy each: the same file given twice is two rows
            results.append(replace(saved[item]))
            continue
        res = evaluate(item, **opts)
        results.append(Result(Path(item).name, list(res.hits), res.episode_set()))
    if oracle:
        res = evaluate(oracle=True, **opts)
        results.append(Result("oracle", list(res.hits), res.episode_set()))
    names = _unique([r.name for r in results])
    for r, n in zip(results, names, strict=True):
        r.name = n
    for r in results[1:]:
        check_paired(results[0].episodes, r.episodes, (results[0].name, r.name))
    hits = {r.name: r.hits for r in results}
    pairs = compare_all(hits)
    fr = friedman(hits) if len(results) >= 3 else None
    return Comparison(results, pairs, fr)
