"""`evtjax run`: a study file into a results directory (resumable), then its report."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

from evtjax.commands.flags import count
from evtjax.errors import EvtjaxError


def add(sub) -> None:
    p = sub.add_parser("run", help="run a study (TOML) into a results directory, then report")
    p.add_argument("study", type=Path, help="the study file, e.g. studies/quick.toml")
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="DIR",
        help="results directory; an existing one is resumed from its finished chunks",
    )
    p.add_argument(
        "--chunks", metavar="A:B", help="run only chunks A..B-1 (half-open, like a slice)"
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=count("workers", 1, 1024),
        metavar="N",
        help="run the chunks as tasks on a local Dask cluster of N worker processes (the cluster extra)",
    )
    where.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the chunks as tasks on an existing Dask scheduler, e.g. tcp://10.0.0.5:8786",
    )
    p.add_argument("--no-report", action="store_true", help="skip the report at the end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args) -> None:
    from evtjax.commands.flags import readable_file

    readable_file(args.study, "study file")  # before the study loader imports JAX

    from evtjax.report import write_report
    from evtjax.study.loading import load_studies
    from evtjax.study.runner import parse_chunks
    from evtjax.study.store import check_run_dir, is_complete, locked

    studies = load_studies(args.study)  # the whole file is validated before anything is written
    suite = studies[0].part
    if suite and args.chunks is not None:
        raise EvtjaxError(
            f"{args.study}: --chunks applies to single studies, not to a file of parts"
        )
    ranges = [parse_chunks(args.chunks, study.n_chunks) for study in studies]
    if args.workers is not None or args.scheduler is not None:
        from evtjax.study.cluster import require_distributed

        require_distributed()  # before --out is created
    complete = True
    fresh = []
    # The lock also proves --out writable before the first chunk is computed; a cluster is
    # reached first, so that a wrong --scheduler leaves no directory behind.
    with _runner(args) as run_one, locked(args.out):
        for study in studies:
            check_run_dir(study, args.out / study.name if suite else args.out)
        if suite:
            from evtjax.study.store import write_suite_index

            write_suite_index(args.out, studies)
        for study, chunks in zip(studies, ranges, strict=True):
            out = args.out / study.name if suite else args.out
            _describe(study)
            bar = _Bar(enabled=not args.quiet)
            try:
                manifest = run_one(
                    study,
                    out,
                    chunks=chunks,
                    progress_fn=bar,
                    on_repair=lambda line: print(line, file=sys.stderr),
                )
            finally:
                bar.close()
            done = len(manifest["chunks_done"])
            complete &= is_complete(manifest)
            if bar.total == 0:
                print(
                    f"nothing to do: {done}/{study.n_chunks} chunks already done in {out}",
                    file=sys.stderr,
                )
            else:
                print(f"{done}/{study.n_chunks} chunks done in {out}", file=sys.stderr)
            failed = sorted(manifest.get("chunks_failed", {}).items(), key=_by_index)
            for chunk, error in failed:
                print(f"chunk {chunk} failed twice, left pending: {error}", file=sys.stderr)
            if failed and not done:
                chunk, error = failed[0]
                raise EvtjaxError(
                    f"{out}: every chunk run failed twice ({len(failed)}), no results to report; "
                    f"the first, chunk {chunk}: {error}"
                )
            if suite and not args.no_report and done:
                write_report(out)
                fresh.append(out)
        if not args.no_report:
            path = write_report(args.out, fresh_parts=tuple(fresh))
            note = "" if complete else " (partial: not every chunk is done)"
            print(f"wrote {path}{note}", file=sys.stderr)


def _by_index(item: tuple[str, str]) -> int:
    return int(item[0])


def _describe(study) -> None:
    clipped = (
        f" (chunk_size {study.chunk_size_requested} clipped to the trials)"
        if study.chunk_size_requested not in (None, study.chunk_size)
        else ""
    )
    print(
        f"study {study.name}: {study.experiment}, {len(study.objects)} objects x "
        f"{study.trials} trials, {study.n_chunks} chunks of {study.chunk_size}{clipped}",
        file=sys.stderr,
    )


@contextlib.contextmanager
def _runner(args):
    """run_study in process, or, with --workers / --scheduler, on one Dask cluster for every
    part of the file (Dask is imported only then)."""
    if args.workers is None and args.scheduler is None:
        from evtjax.study.runner import run_study

        yield run_study
        return
    from evtjax.study.cluster import connect, run_study_on_cluster

    with connect(workers=args.workers, scheduler=args.scheduler) as client:
        where = args.scheduler or f"a local cluster of {args.workers} worker processes"
        print(f"running chunks on {where}", file=sys.stderr)
        yield lambda *a, **kw: run_study_on_cluster(*a, client=client, **kw)


class _Bar:
    """run_study's progress_fn as a tqdm bar on stderr (trials, rate, ETA), opened at the first
    call (after the files are checked, so repair lines come before it)."""

    def __init__(self, enabled: bool = True):
        self.enabled, self.bar, self.total = enabled, None, None

    def __call__(self, done: int, total: int, label: str) -> None:
        self.total = total
        if not self.enabled or total == 0:  # nothing to run: no empty bar
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="trial", file=sys.stderr, dynamic_ncols=True)
        if label:
            # Inside a chunk the trials may not move for a while; the label (its pushes) does.
            self.bar.set_postfix_str(label, refresh=done == self.bar.n)
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
