"""The client against a live ``ttt serve``: every step of the flow, its DataFrames checked
against the JSON routes they come from, and its failures."""

from __future__ import annotations

import io
import json
import shutil
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import pandas as pd
import pytest

from tidal_torque import Client, JobFailed, RegistrationFailed, TTTError
from tidal_torque import client as client_module
from tidal_torque.files import gadget_header, redshift_label
from tidal_torque.frames import BIN_COLUMNS, TABLE_COLUMNS


def raw(client: Client, route: str, **params):
    """The JSON of a route read with plain requests, to check the client against."""
    response = client.session.get(client.url + route, params=params or None, timeout=60)
    response.raise_for_status()
    return response.json()


# ----- offline: labels and headers -------------------------------------------------------


@pytest.mark.parametrize(
    ("z", "label"),
    [
        (50.0, "z50"),
        (3.01469667236608, "z3"),
        (1.2055407892147634, "z1.2"),
        (0.5975004089668314, "z0.6"),
        (0.0, "z0"),
        (-0.0, "z0"),
        (0.02, "z0.02"),
        (127.0, "z127"),
    ],
)
def test_labels_as_ttt_remote_names_them(z: float, label: str) -> None:
    assert redshift_label(z) == label


@pytest.mark.parametrize(
    ("path", "label"),
    [
        ("run7/snapdir_005/snap_005", "snap_005"),
        ("run7/snapdir_005/snap_005.3", "snap_005"),
        ("run7/snap_005.3.hdf5", "snap_005"),
        ("snapshot_005.hdf5", "snapshot_005"),
        ("groups_005/fof_subhalo_tab_005.0.hdf5", "fof_subhalo_tab_005"),
        ("odd name+1", "odd_name_1"),
    ],
)
def test_a_registered_path_is_labelled_by_its_file_or_set_name(path: str, label: str) -> None:
    assert client_module.register_label(path) == label


def test_gadget_headers_are_read_in_format_1_and_2_and_either_byte_order(
    run_dir: Path, tmp_path: Path
) -> None:
    original = (run_dir / "snapshot_000").read_bytes()
    header = gadget_header(run_dir / "snapshot_000")
    assert header is not None and header.kind == "snapshot"
    assert header.redshift == pytest.approx(50.0) and header.num_files == 1
    # Format 2: an 8-byte block label record before the header record.
    format2 = tmp_path / "format2"
    format2.write_bytes(struct.pack("<i4sii", 8, b"HEAD", 264, 8) + original)
    assert gadget_header(format2) == header
    # The other byte order: the header record's markers and fields swapped.
    (marker,) = struct.unpack("<i", original[:4])
    body = bytearray(original[4 : 4 + marker])
    struct.pack_into(">d", body, 80, struct.unpack_from("<d", body, 80)[0])
    struct.pack_into(">i", body, 124, struct.unpack_from("<i", body, 124)[0])
    swapped = tmp_path / "swapped"
    swapped.write_bytes(struct.pack(">i", marker) + bytes(body) + struct.pack(">i", marker))
    assert gadget_header(swapped) == header
    assert gadget_header(run_dir / "manifest.json") is None


# ----- simulations -----------------------------------------------------------------------


def test_simulations_are_created_and_listed(client: Client, run_dir: Path, name: str) -> None:
    manifest = json.loads((run_dir / "manifest.json").read_text())
    sim = client.create_simulation(name, manifest=run_dir)
    assert sim["name"] == name
    assert sim["softening"] == manifest["softening_mpc_h"]
    for key in ("transfer", "gamma", "n", "sigma8"):
        assert sim["spectrum"][key] == manifest["params"]["spectrum"][key]
    assert sim["cosmology"] is None
    listed = client.simulations()
    assert sim["id"] in [s["id"] for s in listed]
    assert client.simulation(sim["id"])["name"] == name
    assert client.simulation(sim)["id"] == sim["id"]

    with pytest.raises(TTTError) as taken:
        client.create_simulation(name)
    assert taken.value.status == 409
    assert name in taken.value.detail

    with pytest.raises(TTTError) as invalid:
        client.create_simulation(name + "-bad", softening=-1.0)
    assert invalid.value.status == 422
    assert invalid.value.field == "softening"
    assert "422" in str(invalid.value) and "softening" in str(invalid.value)


def test_simulations_follows_every_page(client: Client, name: str) -> None:
    before = len(client.simulations())
    ids = [client.create_simulation(f"{name}-{i}")["id"] for i in range(3)]
    original = client_module._PAGE
    client_module._PAGE = 2
    try:
        listed = [s["id"] for s in client.simulations()]
    finally:
        client_module._PAGE = original
    assert len(listed) == before + 3
    assert listed[-3:] == ids


# ----- uploads ---------------------------------------------------------------------------


def test_an_interrupted_upload_resumes_and_skips_what_is_stored(
    client: Client, run_dir: Path, name: str, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    sim = client.create_simulation(name, manifest=run_dir)
    real_put = Client._put_part
    calls = []

    def cut_after_first(self, sim_id, part, bar):
        calls.append(part.label)
        if len(calls) > 1:
            raise TTTError(None, "connection lost", method="PUT", url="(test)")
        return real_put(self, sim_id, part, bar)

    monkeypatch.setattr(Client, "_put_part", cut_after_first)
    with pytest.raises(TTTError, match="connection lost"):
        client.upload(sim, run_dir)
    monkeypatch.undo()
    stored = client.snapshots(sim)
    assert [s["label"] for s in stored] == ["z50"]
    assert stored[0]["complete"] is True

    # Again: the first snapshot is found stored (same SHA-256) and skipped, the rest sent.
    capsys.readouterr()
    again = client.upload(sim, run_dir)
    assert isinstance(again, pd.DataFrame)
    assert list(again.columns) == ["path", "label", "part", "parts", "bytes", "outcome"]
    assert list(again["label"]) == ["z50", "z0"]
    assert list(again["outcome"]) == ["skipped", "stored"]
    assert list(again["bytes"]) == [
        (run_dir / "snapshot_000").stat().st_size,
        (run_dir / "snapshot_001").stat().st_size,
    ]
    err = capsys.readouterr().err
    assert "manifest.json: neither a Gadget snapshot nor a halo catalogue, passed over" in err
    assert "already stored as z50, skipped" in err
    assert "1 file(s) uploaded, 1 already stored" in err
    assert sorted(s["label"] for s in client.snapshots(sim)) == ["z0", "z50"]

    # Once everything is there, nothing is sent.
    third = client.upload(sim, run_dir, progress=False)
    assert list(third["outcome"]) == ["skipped", "skipped"]


def test_an_upload_cut_off_mid_file_leaves_nothing_and_is_sent_again(
    client: Client, run_dir: Path, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    sim = client.create_simulation(name, manifest=run_dir)
    real_read = client_module._CountingReader.read

    class Cut(Exception):
        pass

    def read_a_first_chunk(self, n=-1):
        if self.sent > 0:
            raise Cut("stopped after a first chunk")
        return real_read(self, min(n, 4096) if n and n > 0 else 4096)

    monkeypatch.setattr(client_module._CountingReader, "read", read_a_first_chunk)
    with pytest.raises(Exception, match="stopped after a first chunk"):
        client.upload(sim, run_dir / "snapshot_000", progress=False)
    monkeypatch.undo()
    assert client.snapshots(sim) == []
    again = client.upload(sim, run_dir / "snapshot_000", progress=False)
    assert list(again["outcome"]) == ["stored"]
    assert client.snapshot(sim, "z50")["complete"] is True


def test_an_upload_under_a_label_of_ones_own(client: Client, run_dir: Path, name: str) -> None:
    sim = client.create_simulation(name)
    one = client.upload(sim, run_dir / "snapshot_000", label="initial", progress=False)
    assert list(one["outcome"]) == ["stored"]
    snap = client.snapshot(sim, "initial")
    assert snap["complete"] is True
    assert snap["header"]["redshift"] == pytest.approx(50.0)
    mapped = client.upload(sim, {"final": run_dir / "snapshot_001"}, progress=False)
    assert list(mapped["label"]) == ["final"]
    # Other bytes under a stored label and part: the server's 409, with its detail.
    with pytest.raises(TTTError) as conflict:
        client.upload(sim, {"initial": run_dir / "snapshot_001"}, progress=False)
    assert conflict.value.status == 409
    assert conflict.value.detail


def test_a_file_that_is_no_snapshot_is_refused_with_the_servers_detail(
    client: Client, name: str, tmp_path: Path
) -> None:
    sim = client.create_simulation(name)
    junk = tmp_path / "junk"
    junk.write_bytes(b"not a snapshot at all" * 100)
    with pytest.raises(ValueError, match="neither a Gadget snapshot"):
        client.upload(sim, junk, progress=False)
    with pytest.raises(TTTError) as refused:
        client.upload(sim, {"junk": junk}, progress=False)
    assert refused.value.status == 422
    assert refused.value.problem["type"].startswith("urn:tidal-torque:problem:")


# ----- jobs ------------------------------------------------------------------------------


def test_a_job_is_submitted_and_waited_for(client: Client, finished_job: dict, capsys) -> None:
    assert finished_job["status"] == "succeeded"
    assert finished_job["error"] is None
    # Waiting on a finished job answers at once, with a line for its state.
    capsys.readouterr()
    again = client.wait(finished_job["id"], progress=True)
    assert again["id"] == finished_job["id"]
    assert f"job {finished_job['id']}: succeeded" in capsys.readouterr().err
    assert finished_job["id"] in [j["id"] for j in client.jobs(status="succeeded")]


def test_wait_raises_job_failed_with_the_jobs_error(
    client: Client, run_dir: Path, name: str
) -> None:
    # The run is Einstein–de Sitter; ΛCDM stated over its headers fails the job.
    lcdm = {"omega_m": 0.3, "omega_lambda": 0.7, "h": 0.7}
    sim = client.create_simulation(name, manifest=run_dir, cosmology=lcdm)
    client.upload(sim, run_dir, progress=False)
    job = client.submit(sim, {})
    with pytest.raises(JobFailed) as failed:
        client.wait(job, poll=0.2, timeout=300, progress=False)
    error = failed.value.error
    assert "Ω_m = 0.3" in error and "cosmology.headers" in error, error
    assert failed.value.job["status"] == "failed"
    assert failed.value.job["error"] == error
    assert str(failed.value) == f"job {job['id']} failed: {error}"
    assert isinstance(failed.value, TTTError)
    # Its results are not there: 409 with the reason.
    with pytest.raises(TTTError) as none:
        client.tables(job)
    assert none.value.status == 409 and "failed" in none.value.detail


def test_a_spec_file_is_submitted_and_a_bad_spec_refused(
    client: Client, finished_job: dict, tmp_path: Path
) -> None:
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"correlations": None}))
    job = client.submit(finished_job["simulation"], spec)
    assert job["spec"] == {"correlations": None}
    client.wait(job, poll=0.2, timeout=300, progress=False)
    bad = {"correlations": {"errors": {"method": "bootstrap", "samples": 1, "seed": 1}}}
    spec.write_text(json.dumps(bad))
    with pytest.raises(TTTError) as refused:
        client.submit(finished_job["simulation"], spec)
    assert refused.value.status == 422
    assert "samples" in str(refused.value)


def test_wait_gives_up_after_its_timeout(
    client: Client, finished_job: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    running = {**finished_job, "status": "running", "stage": "haloes", "fraction": 0.5}
    monkeypatch.setattr(client, "job", lambda job: running)
    with pytest.raises(TimeoutError, match="still running"):
        client.wait(finished_job, poll=0.01, timeout=0.05, progress=False)


# ----- results ---------------------------------------------------------------------------


def test_tables_are_one_long_frame_of_both_tables(client: Client, finished_job: dict) -> None:
    job = finished_job["id"]
    amplitude = raw(client, f"/v1/jobs/{job}/tables/amplitude")
    angle = raw(client, f"/v1/jobs/{job}/tables/angle")
    tables = client.tables(finished_job)
    assert list(tables.columns) == ["table", *TABLE_COLUMNS]
    assert len(tables) == len(amplitude) + len(angle) > 0
    assert list(tables["table"]) == ["amplitude"] * len(amplitude) + ["angle"] * len(angle)
    one = client.tables(job, "amplitude")
    assert len(one) == len(amplitude)
    assert one["mean"].tolist() == pytest.approx([r["mean"] for r in amplitude], nan_ok=True)
    assert one["method"].tolist() == [r["method"] for r in amplitude]
    with pytest.raises(ValueError):
        client.tables(job, "spin")


def test_haloes_walk_every_page_and_split_vectors(client: Client, finished_job: dict) -> None:
    job = finished_job["id"]
    records = raw(client, f"/v1/jobs/{job}/haloes", limit=500)
    assert records["next_cursor"] is None and records["items"]
    items = records["items"]
    haloes = client.haloes(job, page_size=1)  # one request per halo: every page is walked
    assert len(haloes) == len(items)
    assert haloes["id"].tolist() == [h["id"] for h in items]
    for column in ["mass", "n_bound", "n_fof", "q_bar_x", "q_bar_y", "q_bar_z"]:
        assert column in haloes.columns, column
    assert "q_bar" not in haloes.columns
    labels = sorted(items[0]["l_true"])
    assert labels == ["z0", "z50"]
    for label in labels:
        for axis in "xyz":
            assert f"l_true/{label}_{axis}" in haloes.columns
            assert f"x/{label}_{axis}" in haloes.columns
    first = items[0]
    assert haloes.loc[0, "q_bar_y"] == pytest.approx(first["q_bar"][1])
    assert haloes.loc[0, "l_true/z0_z"] == pytest.approx(first["l_true"]["z0"][2])
    assert haloes.loc[0, "mass"] == pytest.approx(first["mass"])
    # The columns are the server's own CSV's, names and values: one vocabulary.
    csv = client.session.get(client.url + f"/v1/jobs/{job}/haloes", params={"format": "csv"})
    csv.raise_for_status()
    served = pd.read_csv(io.StringIO(csv.text))
    assert sorted(served.columns) == sorted(haloes.columns)
    for column in served.columns:
        assert served[column].tolist() == pytest.approx(haloes[column].tolist(), nan_ok=True)
    # The particle-count filter is the server's.
    least = int(haloes["n_bound"].max())
    big = client.haloes(job, min_particles=least)
    assert len(big) == sum(h["n_bound"] >= least for h in items)


def test_correlations_are_one_row_per_bin(client: Client, finished_job: dict) -> None:
    job = finished_job["id"]
    doc = raw(client, f"/v1/jobs/{job}/correlations")
    bins = sum(len(v["bins"]) for s in doc["sets"] for v in s["variants"])
    assert bins > 0
    frame = client.correlations(job)
    assert len(frame) == bins
    for column in ["selection", "variant", "set_haloes", "haloes", *BIN_COLUMNS]:
        assert column in frame.columns, column
    variants = [v["name"] for s in doc["sets"] for v in s["variants"]]
    assert sorted(frame["variant"].unique()) == sorted(set(variants))
    eta2 = client.correlations(job, statistic="eta2")
    assert len(eta2) == bins
    assert "eta2" in eta2.columns and "eta" not in eta2.columns
    one = client.correlations(job, statistic="eta", variant="true_ic")
    assert set(one["variant"]) == {"true_ic"}
    assert "eta2" not in one.columns
    with pytest.raises(TTTError) as bad:
        client.correlations(job, statistic="eta3")
    assert bad.value.status == 400


def test_figures_are_saved_as_svg_and_png(
    client: Client, finished_job: dict, tmp_path: Path
) -> None:
    job = finished_job["id"]
    names = [f["name"] for f in client.figures(job)]
    assert "eta2" in names
    svg = client.figure(job, "eta2", tmp_path / "eta2.svg")
    assert ET.parse(svg).getroot().tag.endswith("svg")
    pytest.importorskip("cairosvg", reason="PNG needs the png extra")
    png = client.figure(job, "amplitude-initial", tmp_path / "fig1.png")
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    assert width > 100 and height > 100
    with pytest.raises(TTTError) as missing:
        client.figure(job, "no-such-figure", tmp_path / "x.svg")
    assert missing.value.status == 404
    with pytest.raises(ValueError):
        client.figure(job, "eta2", tmp_path / "eta2.pdf")


# ----- failures --------------------------------------------------------------------------


def test_a_bad_token_raises_401(client: Client) -> None:
    stranger = Client(client.url, "ttt_" + "0" * 64)
    with pytest.raises(TTTError) as refused:
        stranger.simulations()
    assert refused.value.status == 401
    assert refused.value.detail
    assert "401" in str(refused.value) and "TTT_TOKEN" in str(refused.value)


def test_an_unreachable_server_says_so() -> None:
    nobody = Client("http://127.0.0.1:9", "t", timeout=5)
    with pytest.raises(TTTError) as down:
        nobody.simulations()
    assert down.value.status is None
    assert "cannot connect to http://127.0.0.1:9" in str(down.value)


def test_url_and_token_come_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TTT_URL", "http://127.0.0.1:1/")
    monkeypatch.setenv("TTT_TOKEN", "t")
    monkeypatch.setenv("TTT_CA_CERT", "/etc/site-ca.pem")
    c = Client()
    assert c.url == "http://127.0.0.1:1"
    assert c.session.verify == "/etc/site-ca.pem"
    assert Client(verify=False).session.verify is False
    monkeypatch.delenv("TTT_TOKEN")
    with pytest.raises(ValueError, match="TTT_TOKEN"):
        Client()
    with pytest.raises(ValueError, match="http"):
        Client("localhost:8080", "t")


# ----- in place ---------------------------------------------------------------------------


def test_register_in_place_waits_for_the_check(
    client: Client, run_dir: Path, import_root: Path, name: str
) -> None:
    sim = client.create_simulation(name, manifest=run_dir)
    here = import_root / name
    here.mkdir()
    shutil.copy(run_dir / "snapshot_000", here / "snapshot_000")
    shutil.copy(run_dir / "snapshot_001", here / "snapshot_001")
    (here / "junk").write_bytes(b"no snapshot" * 1000)

    snap = client.register(sim, f"{name}/snapshot_000", label="z50")
    assert snap["registration"]["state"] == "ready"
    assert snap["complete"] is True
    assert snap["files"][0]["path"] == f"{name}/snapshot_000"
    default = client.register(sim, f"{name}/snapshot_001")
    assert default["label"] == "snapshot_001"
    assert default["registration"]["state"] == "ready"

    with pytest.raises(RegistrationFailed) as refused:
        client.register(sim, f"{name}/junk", poll=0.1)
    assert refused.value.snapshot["registration"]["state"] == "failed"
    assert refused.value.detail
    with pytest.raises(TTTError) as outside:
        client.register(sim, "../../etc/passwd", label="escape")
    assert outside.value.status == 422
