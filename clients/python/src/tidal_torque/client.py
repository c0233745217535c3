"""The client: one :class:`Client` per service and token, a method per step of the flow."""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, Callable, Union
from urllib.parse import quote

import pandas as pd
import requests

from .errors import JobFailed, RegistrationFailed, TTTError
from .files import Part, PathLike, Uploadable, collect_parts, sha256_file
from .frames import correlation_frame, halo_frame, table_frame

try:  # Progress bars are optional: without tqdm, notes and stage changes go to stderr.
    from tqdm.auto import tqdm as _tqdm
except ImportError:  # pragma: no cover - depends on the environment
    _tqdm = None

#: A simulation or job: its id, or the dict the service answered with.
Ref = Union[int, dict[str, Any]]

_JSON_TIMEOUT_S = 120.0
_CONNECT_TIMEOUT_S = 10.0
_PAGE = 500
_FINAL = ("succeeded", "failed", "cancelled")


class Client:
    """A connection to ``ttt serve`` (API v1) as one token.

    Args:
        url: The service's base URL, e.g. ``http://127.0.0.1:8080`` (default: ``TTT_URL``).
        token: An API token, as ``ttt token create`` prints it (default: ``TTT_TOKEN``).
        verify: Passed to requests: ``True`` to check the server's certificate against the
            system's CAs, a CA bundle's path for a site's own CA, ``False`` not to check
            (default: ``TTT_CA_CERT`` if set, else ``True``).
        timeout: Seconds a JSON request may take. Uploads and downloads take as long as their
            bytes need (only connecting is bounded).
        progress: Whether long steps (uploads, hashing, waits) show progress on stderr, unless a
            call says otherwise: bars with tqdm on a terminal, else a line per note or stage.

    Raises:
        ValueError: Without a URL or token, or with a URL that is not http:// or https://.
    """

    def __init__(
        self,
        url: str | None = None,
        token: str | None = None,
        *,
        verify: bool | str | None = None,
        timeout: float = _JSON_TIMEOUT_S,
        progress: bool = True,
    ) -> None:
        url = url if url is not None else os.environ.get("TTT_URL")
        token = token if token is not None else os.environ.get("TTT_TOKEN")
        if not url:
            raise ValueError("no URL: pass url= or set TTT_URL (e.g. http://127.0.0.1:8080)")
        if not token:
            raise ValueError(
                "no token: pass token= or set TTT_TOKEN (`ttt token create NAME` prints one)"
            )
        base = url.rstrip("/")
        if not base.startswith(("http://", "https://")):
            raise ValueError(f"{url!r} is not an http:// or https:// URL")
        if verify is None:
            verify = os.environ.get("TTT_CA_CERT") or True
        self.url = base
        self.timeout = timeout
        self.progress = progress
        self.session = requests.Session()
        self.session.headers["Authorization"] = f"Bearer {token.strip()}"
        self.session.verify = verify

    def __repr__(self) -> str:
        return f"Client({self.url!r})"

    # ----- requests ---------------------------------------------------------------------

    def request(
        self,
        method: str,
        route: str,
        *,
        bulk: bool = False,
        **kwargs: Any,
    ) -> requests.Response:
        """``method route`` (a path under the base URL), its answer if the status is below 400.

        Raises:
            TTTError: With the status and the problem's detail, or (``status`` ``None``) when
                the server could not be reached.
        """
        url = self.url + route
        timeout = (_CONNECT_TIMEOUT_S, None) if bulk else self.timeout
        try:
            response = self.session.request(method, url, timeout=timeout, **kwargs)
        except requests.ConnectionError as e:
            raise self._unreachable(method, route, e) from e
        except requests.Timeout as e:
            raise TTTError(
                None, f"no answer within {self.timeout} s", method=method, url=route
            ) from e
        if response.status_code >= 400:
            raise _refusal(method, route, response)
        return response

    def get(self, route: str, **params: Any) -> Any:
        """The JSON of ``GET route`` (``params`` as its query string), e.g.
        ``client.get("/v1/jobs/3/evolution")``."""
        return self._json("GET", route, self.request("GET", route, params=params or None))

    def post(self, route: str, body: Any = None) -> Any:
        """The JSON of ``POST route`` with the JSON ``body``."""
        return self._json("POST", route, self.request("POST", route, json=body))

    def _json(self, method: str, route: str, response: requests.Response) -> Any:
        try:
            return response.json()
        except ValueError as e:
            raise TTTError(
                response.status_code,
                "the answer is not JSON",
                method=method,
                url=route,
            ) from e

    def _unreachable(self, method: str, route: str, e: Exception) -> TTTError:
        text = str(e)
        if "refused" in text.lower():
            detail = (
                f"cannot connect to {self.url}: connection refused (is `ttt serve` running there?)"
            )
        elif "name or service not known" in text.lower() or "nodename" in text.lower():
            detail = f"cannot connect to {self.url}: host not found"
        else:
            detail = text
        return TTTError(None, detail, method=method, url=route)

    def _pages(self, route: str, params: dict[str, Any] | None = None) -> Iterator[Any]:
        """Every item of a paged listing, following ``next_cursor``."""
        query: dict[str, Any] = {"limit": _PAGE, **(params or {})}
        while True:
            page = self.get(route, **query)
            yield from page["items"]
            cursor = page.get("next_cursor")
            if cursor is None:
                return
            query["cursor"] = cursor

    # ----- simulations ------------------------------------------------------------------

    def simulations(self) -> list[dict[str, Any]]:
        """Your simulations (an admin's: everyone's), every page, in id order."""
        return list(self._pages("/v1/simulations"))

    def simulation(self, sim: Ref) -> dict[str, Any]:
        """One simulation."""
        return self.get(f"/v1/simulations/{_id(sim)}")

    def create_simulation(
        self,
        name: str,
        *,
        softening: float | None = None,
        spectrum: dict[str, Any] | None = None,
        cosmology: dict[str, Any] | None = None,
        manifest: PathLike | None = None,
        **fields: Any,
    ) -> dict[str, Any]:
        """Creates a simulation: what the snapshots' headers do not carry.

        Args:
            name: Unique among your simulations (409 otherwise).
            softening: Comoving Plummer softening, Mpc/h, in (0, 10].
            spectrum: The linear power spectrum, e.g. ``{"transfer": "ebw", "gamma": 0.21,
                "n": 1, "sigma8": 0.51}``.
            cosmology: ``{"omega_m", "omega_lambda", "h"}``, only to state it over the headers'.
            manifest: A ``ttt synth`` run's ``manifest.json`` (or its directory): its softening
                and spectrum, as ``ttt remote simulations create --manifest`` takes them (not
                its cosmology: the headers carry that). Explicit arguments override it.
            fields: Any other field of ``NewSimulation`` (``units``, ``lagrangian``).

        Returns:
            The simulation, with its ``id``.
        """
        body: dict[str, Any] = {"name": name}
        if manifest is not None:
            body.update(manifest_fields(manifest))
        for key, value in (("softening", softening), ("spectrum", spectrum)):
            if value is not None:
                body[key] = value
        if cosmology is not None:
            body["cosmology"] = cosmology
        body.update(fields)
        return self.post("/v1/simulations", body)

    def delete_simulation(self, sim: Ref) -> None:
        """Deletes a simulation with its snapshots and finished jobs (409 while a job runs)."""
        self.request("DELETE", f"/v1/simulations/{_id(sim)}")

    def snapshots(self, sim: Ref) -> list[dict[str, Any]]:
        """The simulation's snapshots, by label, complete or not."""
        return self.get(f"/v1/simulations/{_id(sim)}/snapshots")["items"]

    def snapshot(self, sim: Ref, label: str) -> dict[str, Any]:
        """One snapshot: its header once complete, its files, its registration if in place."""
        return self.get(f"/v1/simulations/{_id(sim)}/snapshots/{quote(label, safe='')}")

    # ----- uploads ----------------------------------------------------------------------

    def upload(
        self,
        sim: Ref,
        paths: Uploadable,
        *,
        label: str | None = None,
        progress: bool | None = None,
    ) -> pd.DataFrame:
        """Uploads snapshots and halo catalogues, skipping what is stored: run it again after an
        interruption and it resumes.

        Gadget binary files are labelled as ``ttt remote upload`` labels them: a snapshot by its
        header's redshift (``z0``, ``z1.2``), a GADGET-4 catalogue ``fof_`` and its redshift's;
        a file whose ``NumFiles`` is above one is that part (from its name's ``.<part>``). A
        part already stored under its label with the same SHA-256 is skipped (hashed locally
        first); any other is sent whole, streamed from disk. A part cut off mid-way leaves
        nothing on the server and is sent again.

        Args:
            sim: The simulation.
            paths: A file, a directory (its Gadget files; others are passed over), the base
                name of a multi-file snapshot (``snapshot_005`` for ``snapshot_005.0``, …),
                several of these, or a mapping ``{label: path or [parts in order]}`` (needed for
                HDF5 and Rockstar files, whose headers this client does not read).
            label: The label for a single snapshot, instead of its redshift's.
            progress: A bar of the bytes (default: the client's setting).

        Returns:
            One row per file: ``path``, ``label``, ``part``, ``parts``, ``bytes`` and
            ``outcome`` (``stored``, ``duplicate`` when the server already had these bytes, or
            ``skipped`` when they were found stored before sending).

        Raises:
            TTTError: A refused file (the server's detail: not valid Gadget, over
                ``--max-upload-bytes``, other bytes already under that part, …).
            ValueError: Files that cannot be labelled.
        """
        show = self.progress if progress is None else progress
        sim_id = _id(sim)
        parts = collect_parts(paths, label, lambda text: _note(show, text))
        route = f"/v1/simulations/{sim_id}/snapshots"
        stored = {
            (s["label"], f["part"]): f.get("sha256") or ""
            for s in self.get(route)["items"]
            for f in s["files"]
        }
        bar = _Progress(show, total=sum(p.bytes for p in parts), desc="upload")
        rows = []
        try:
            for p in parts:
                what = f"{p.label} part {p.part}/{p.parts}" if p.parts > 1 else p.label
                sha = stored.get((p.label, p.part))
                if sha and sha256_file(p.path) == sha:
                    bar.note(f"{p.path}: already stored as {what}, skipped")
                    bar.update(p.bytes)
                    rows.append(_row(p, "skipped"))
                    continue
                bar.describe(f"{p.path.name} → {what}")
                answer, created = self._put_part(sim_id, p, bar)
                outcome = "stored" if created else "duplicate"
                said = "stored" if created else "the same bytes were already stored"
                more = (
                    "" if answer.get("complete") else " (snapshot incomplete: more parts to come)"
                )
                bar.note(f"{p.path}: {what} {said}{more}")
                rows.append(_row(p, outcome))
        finally:
            bar.close()
        sent = sum(r["outcome"] != "skipped" for r in rows)
        bar.note(f"{sent} file(s) uploaded, {len(rows) - sent} already stored")
        return pd.DataFrame(rows, columns=["path", "label", "part", "parts", "bytes", "outcome"])

    def _put_part(self, sim_id: int, p: Part, bar: _Progress) -> tuple[dict[str, Any], bool]:
        """Sends one file; the answer and whether the part is new (201)."""
        route = f"/v1/simulations/{sim_id}/snapshots/{quote(p.label, safe='')}"
        params = {"part": p.part, "parts": p.parts} if p.parts > 1 else None
        with p.path.open("rb") as f:
            body = _CountingReader(f, p.bytes, bar.update)
            try:
                response = self.request(
                    "PUT",
                    route,
                    bulk=True,
                    params=params,
                    data=body,
                    headers={"Content-Type": "application/octet-stream"},
                )
            except TTTError as e:
                if e.status is None and body.sent < p.bytes:
                    raise TTTError(
                        None,
                        f"uploading {p.path}: the server closed the connection while the file "
                        "was being sent (it answers 413 before reading a body over its "
                        "--max-upload-bytes, or it stopped)",
                        method="PUT",
                        url=route,
                    ) from e
                raise
        return self._json("PUT", route, response), response.status_code == 201

    def register(
        self,
        sim: Ref,
        path: str,
        *,
        label: str | None = None,
        wait: bool = True,
        poll: float = 0.5,
    ) -> dict[str, Any]:
        """Registers a snapshot (or halo catalogue) where it lies, under one of the server's
        import roots (``ttt serve --import-root``), without uploading it.

        Args:
            sim: The simulation.
            path: Relative to an import root: a file, one part of a multi-file set, or the
                set's base name.
            label: Default: the file's name without ``.hdf5`` and part number (``snap_005`` for
                ``snapdir_005/snap_005.3``), as ``ttt remote register`` labels it.
            wait: Wait until the server has checked and hashed the files.
            poll: Seconds between polls while waiting.

        Returns:
            The snapshot, with its ``registration`` (``ready`` once waited for).

        Raises:
            TTTError: 403 from a server without import roots, 422 for a path that is not one of
                a root's files, 409 for a label that holds files.
            RegistrationFailed: When waiting, the check refused the files (its error).
        """
        label = label if label is not None else register_label(path)
        route = f"/v1/simulations/{_id(sim)}/snapshots/{quote(label, safe='')}"
        snapshot = self.post(route, {"path": path})
        while wait:
            state = (snapshot.get("registration") or {}).get("state", "ready")
            if state == "ready":
                break
            if state == "failed":
                raise RegistrationFailed(snapshot)
            time.sleep(poll)
            snapshot = self.get(route)
        return snapshot

    def import_roots(self) -> list[str]:
        """The server's import roots (admin tokens only: 403 otherwise)."""
        return self.get("/v1/import-roots")["roots"]

    # ----- jobs -------------------------------------------------------------------------

    def submit(self, sim: Ref, spec: dict[str, Any] | PathLike | None = None) -> dict[str, Any]:
        """Submits an analysis job on the simulation.

        Args:
            sim: The simulation.
            spec: ``ttt analyze --spec``'s job spec, as a dict or a JSON file's path; the
                paper's analysis when ``None``.

        Returns:
            The job (``queued``), with its ``id``.
        """
        if isinstance(spec, (str, os.PathLike)):
            spec = json.loads(Path(spec).read_text())
        return self.post("/v1/jobs", {"simulation": _id(sim), "spec": spec or {}})

    def job(self, job: Ref) -> dict[str, Any]:
        """One job: ``status``, ``stage`` and ``fraction``, timings, ``error``."""
        return self.get(f"/v1/jobs/{_id(job)}")

    def jobs(self, status: str | None = None) -> list[dict[str, Any]]:
        """Your jobs (an admin's: everyone's), every page, in id order; only those of
        ``status`` (``queued``, ``running``, ``succeeded``, ``failed``, ``cancelled``) if given."""
        return list(self._pages("/v1/jobs", {"status": status} if status else None))

    def cancel(self, job: Ref) -> dict[str, Any]:
        """Cancels a job: a queued one at once, a running one at its next progress check."""
        return self.post(f"/v1/jobs/{_id(job)}/cancel")

    def wait(
        self,
        job: Ref,
        poll: float = 1.0,
        timeout: float | None = None,
        progress: bool | None = None,
    ) -> dict[str, Any]:
        """Waits for a job to finish, showing its stage and progress.

        Args:
            job: The job.
            poll: Seconds between polls.
            timeout: Seconds to wait at most (``None``: as long as it takes).
            progress: Show the stage (default: the client's setting): a bar with tqdm on a
                terminal, else a line on stderr per change of stage.

        Returns:
            The job, ``succeeded``.

        Raises:
            JobFailed: The job failed or was cancelled; its ``error`` is the exception's.
            TimeoutError: Still not finished after ``timeout`` seconds.
        """
        if not poll > 0:
            raise ValueError("poll must be a positive number of seconds")
        show = self.progress if progress is None else progress
        job_id = _id(job)
        deadline = None if timeout is None else time.monotonic() + timeout
        bar = _Progress(show, total=1000, desc=f"job {job_id}", unit="‰", lines=True)
        try:
            while True:
                status = self.job(job_id)
                state = status.get("status", "unknown")
                stage = status.get("stage")
                bar.describe(
                    f"job {job_id}: {state}: {stage}" if stage else f"job {job_id}: {state}"
                )
                bar.moveto(int(1000 * min(max(status.get("fraction") or 0.0, 0.0), 1.0)))
                if state == "succeeded":
                    return status
                if state in _FINAL:
                    raise JobFailed(status)
                if deadline is not None and time.monotonic() >= deadline:
                    raise TimeoutError(f"job {job_id} is still {state} after {timeout} s")
                time.sleep(poll)
        finally:
            bar.close()

    # ----- results ----------------------------------------------------------------------

    def result(self, job: Ref) -> dict[str, Any]:
        """The whole result document, as ``ttt analyze --out`` writes it (409 unless the job
        succeeded)."""
        return self.get(f"/v1/jobs/{_id(job)}/result")

    def tables(self, job: Ref, table: str | None = None) -> pd.DataFrame:
        """Tables 1 and 2 (Porciani, Dekel & Hoffman 2002) as one long frame.

        One row per table row: a ``table`` column (``amplitude``: Table 1, spin amplitude
        ratios, dimensionless; ``angle``: Table 2, angles between spins in degrees), then
        ``comparison`` (TTT/NB, ZA/NB, NB/NB, TTT/TTT), ``method``, ``z``, ``z_pair`` (NB/NB
        rows: ``"50/0"``), ``stopping`` (t_ta, t_1D, t0, none; ``None`` at the initial time),
        ``n`` (haloes), ``mean``, the percentiles ``p2_5``, ``p15_9``, ``p50``, ``p84_1``,
        ``p97_5``, and ``scatter`` (half the 15.9–84.1 range; of log10 for amplitudes).

        Args:
            job: A succeeded job.
            table: ``amplitude`` or ``angle`` for one table only.
        """
        names = [table] if table else ["amplitude", "angle"]
        for name in names:
            if name not in ("amplitude", "angle"):
                raise ValueError(f"table must be amplitude or angle, not {name!r}")
        job_id = _id(job)
        return table_frame({n: self.get(f"/v1/jobs/{job_id}/tables/{n}") for n in names})

    def halo_records(
        self,
        job: Ref,
        *,
        min_particles: int | None = None,
        max_particles: int | None = None,
        page_size: int = _PAGE,
    ) -> Iterator[dict[str, Any]]:
        """The halo records as the service gives them (nested JSON), every page, lazily."""
        params: dict[str, Any] = {"limit": page_size}
        if min_particles is not None:
            params["min_particles"] = min_particles
        if max_particles is not None:
            params["max_particles"] = max_particles
        route = f"/v1/jobs/{_id(job)}/haloes"
        while True:
            page = self.get(route, **params)
            yield from page["items"]
            if page.get("next_cursor") is None:
                return
            params["cursor"] = page["next_cursor"]

    def haloes(
        self,
        job: Ref,
        *,
        min_particles: int | None = None,
        max_particles: int | None = None,
        page_size: int = _PAGE,
    ) -> pd.DataFrame:
        """Every halo of the job's result, one row each, every page of ``/haloes`` read.

        Columns are the record's fields, flattened: nested objects joined with ``/``
        (``ratio_ic/tophat``, ``ratio_select/tophat/t0``) and 3-vectors split into ``_x``,
        ``_y``, ``_z``: ``q_bar_x`` (the Lagrangian centre, comoving Mpc/h), ``x/z0_x`` (the
        centre of mass at snapshot ``z0``, comoving Mpc/h), ``l_true/z0_x`` (the true angular
        momentum at ``z0``), ``l_model/tophat_x`` (the TTT angular momentum at the initial time
        by shear method). ``mass`` is the bound mass in M☉/h; ``n_fof`` and ``n_bound``
        particle counts.

        Args:
            job: A succeeded job.
            min_particles: Only haloes with at least this many bound particles.
            max_particles: Only haloes with at most this many.
            page_size: Records per request (1 to 500).
        """
        return halo_frame(
            self.halo_records(
                job,
                min_particles=min_particles,
                max_particles=max_particles,
                page_size=page_size,
            )
        )

    def correlations(
        self,
        job: Ref,
        statistic: str | None = None,
        variant: str | None = None,
    ) -> pd.DataFrame:
        """Spin–spin correlations (§8, Figs 11 and 12), one row per (set, variant, bin).

        Columns: the set's ``selection``, ``figure``, ``min_particles``, ``max_particles``,
        ``set_haloes``, ``smoothing_mass`` (M☉/h) and ``smoothing_radius`` (Mpc/h); the
        variant's name as ``variant`` (``true_ic``, ``true_select``, ``ttt_lagrangian``,
        ``ttt_select``), ``spins``, ``positions``, ``haloes``; the bin's ``r_min``, ``r_max``,
        ``r`` (geometric centre; comoving Mpc/h), ``pairs``, ``eta`` = ⟨L̂·L̂′⟩,
        ``eta2`` = ⟨(L̂·L̂′)²⟩ − 1/3 and their one-sigma ``eta_error``, ``eta2_error`` (NaN/None
        where a bin has no pairs).

        Args:
            job: A succeeded job.
            statistic: ``eta`` or ``eta2`` to keep only that statistic (and its error).
            variant: Only the variant of this name.
        """
        params = {k: v for k, v in (("statistic", statistic), ("variant", variant)) if v}
        return correlation_frame(self.get(f"/v1/jobs/{_id(job)}/correlations", **params))

    def figures(self, job: Ref) -> list[dict[str, Any]]:
        """The figures the job's result can draw: ``name``, ``title``, ``paper``, ``href``."""
        return self.get(f"/v1/jobs/{_id(job)}/figures")

    def figure(
        self,
        job: Ref,
        name: str,
        path: PathLike | None = None,
        *,
        compare: list[Ref] | None = None,
    ) -> Path:
        """Saves one figure (``eta2``, ``amplitude-initial``, … as :meth:`figures` lists them).

        The service draws SVG. A ``path`` ending in ``.png`` gets it converted to PNG here,
        which needs ``cairosvg`` (``pip install 'tidal-torque-client[png]'``).

        Args:
            job: A succeeded job.
            name: The figure's name.
            path: Where to save it (default: ``{name}.svg`` in the working directory).
            compare: Other jobs drawn on the same axes (at most 8).

        Returns:
            The path written.
        """
        out = Path(path) if path is not None else Path(f"{name}.svg")
        png = out.suffix.lower() == ".png"
        if png:
            try:
                import cairosvg  # type: ignore[import-untyped]
            except (ImportError, OSError) as e:  # pragma: no cover - depends on the machine
                # cairosvg loads the Cairo library when imported: OSError without it.
                raise ImportError(
                    "saving a figure as PNG needs cairosvg and the Cairo library: pip install "
                    f"'tidal-torque-client[png]' (and libcairo2), or save it as .svg ({e})"
                ) from e
        elif out.suffix.lower() != ".svg":
            raise ValueError(f"{out}: a figure is saved as .svg or .png")
        params = {"compare": ",".join(str(_id(j)) for j in compare)} if compare else None
        route = f"/v1/jobs/{_id(job)}/figures/{quote(name, safe='')}.svg"
        svg = self.request("GET", route, bulk=True, params=params).content
        if png:
            cairosvg.svg2png(bytestring=svg, write_to=str(out))
        else:
            out.write_bytes(svg)
        return out


def manifest_fields(manifest: PathLike) -> dict[str, Any]:
    """The softening and spectrum of a ``ttt synth`` run's manifest (or its directory)."""
    path = Path(manifest)
    if path.is_dir():
        path = path / "manifest.json"
    data = json.loads(path.read_text())
    try:
        spectrum = data["params"]["spectrum"]
        return {
            "softening": data["softening_mpc_h"],
            "spectrum": {k: spectrum[k] for k in ("transfer", "gamma", "n", "sigma8")},
        }
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path} has no softening_mpc_h or params.spectrum ({e})") from e


def register_label(path: str) -> str:
    """The label a registered path gets by default, as ``ttt remote register`` gives it: the
    file's name without ``.hdf5`` and part number, with characters a label cannot hold as
    ``_``."""
    from .files import part_of

    p = Path(path)
    found = part_of(p)
    name = (found[0] if found else p).name
    for ext in (".hdf5", ".h5"):
        if name.endswith(ext):
            name = name[: -len(ext)]
            break
    return "".join(c if c.isascii() and (c.isalnum() or c in "._-") else "_" for c in name)[:100]


def _id(ref: Ref) -> int:
    if isinstance(ref, dict):
        return int(ref["id"])
    return int(ref)


def _row(p: Part, outcome: str) -> dict[str, Any]:
    return {
        "path": str(p.path),
        "label": p.label,
        "part": p.part,
        "parts": p.parts,
        "bytes": p.bytes,
        "outcome": outcome,
    }


def _refusal(method: str, route: str, response: requests.Response) -> TTTError:
    """The error of an answer of 400 or more, from its problem document if it has one."""
    problem: dict[str, Any] | None = None
    try:
        body = response.json()
        if isinstance(body, dict) and isinstance(body.get("detail"), str):
            problem = body
    except ValueError:
        pass
    detail = problem["detail"] if problem else response.text.strip()[:200]
    return TTTError(
        response.status_code,
        detail,
        method=method,
        url=route,
        field=(problem or {}).get("field"),
        problem=problem,
        reason=response.reason or "",
    )


def _note(show: bool, text: str) -> None:
    if show:
        print(text, file=sys.stderr, flush=True)


class _CountingReader:
    """A file as a request body that reports the bytes read; ``len`` gives Content-Length."""

    def __init__(self, f: IO[bytes], size: int, advance: Callable[[int], object]) -> None:
        self._f = f
        self._size = size
        self._advance = advance
        self.sent = 0

    def __len__(self) -> int:
        return self._size

    def read(self, n: int = -1) -> bytes:
        block = self._f.read(n)
        self.sent += len(block)
        self._advance(len(block))
        return block


class _Progress:
    """A tqdm bar on a terminal; otherwise notes (and, with ``lines``, each new description) as
    lines on stderr; nothing at all when not shown."""

    def __init__(
        self,
        show: bool,
        total: int | None,
        desc: str,
        unit: str = "B",
        lines: bool = False,
    ) -> None:
        self.show = show
        self.lines = lines
        self.last = ""
        self.bar = None
        if show and _tqdm is not None and sys.stderr.isatty():
            scale = unit == "B"
            self.bar = _tqdm(
                total=total,
                desc=desc,
                unit=unit,
                unit_scale=scale,
                unit_divisor=1024 if scale else 1000,
                leave=False,
                file=sys.stderr,
            )

    def note(self, text: str) -> None:
        if not self.show:
            return
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        else:
            _note(True, text)

    def describe(self, text: str) -> None:
        if self.bar is not None:
            self.bar.set_description(text, refresh=True)
        elif self.show and self.lines and text != self.last:
            print(text, file=sys.stderr, flush=True)
        self.last = text

    def update(self, n: int) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def moveto(self, n: int) -> None:
        if self.bar is not None:
            self.bar.update(n - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
