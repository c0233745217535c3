#!/usr/bin/env python3
"""The ttt service from Python: a `ttt synth` run in, Table 1 and an eta_2(r) plot out.

Creates a simulation with the run's softening and spectrum (from its manifest.json), uploads
each snapshot under its redshift's label, submits a job, waits for it, prints Table 1's rows
and plots eta_2(r) for every correlation variant. Uses the Python client (clients/python).

    python3 remote_flow.py RUN_DIR [--url URL] [--token TOKEN] [--ca-cert FILE] [--spec SPEC.json]
                           [--png OUT]

URL, TOKEN and the CA file default to the environment's TTT_URL, TTT_TOKEN and TTT_CA_CERT. An
https:// server's certificate is checked against requests' trusted CAs, or the CA file's.
"""

import argparse
import json
import math
import os
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")  # no display needed: the plot goes to a PNG
import matplotlib.pyplot as plt

from tidal_torque import Client, TTTError, redshift_label


def missing(v):
    """Whether a table cell is empty (the API's null, which pandas holds as None or NaN)."""
    return v is None or (isinstance(v, float) and math.isnan(v))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=pathlib.Path, help="a `ttt synth` output directory")
    parser.add_argument("--url", default=os.environ.get("TTT_URL", "http://127.0.0.1:8080"))
    parser.add_argument("--token", default=os.environ.get("TTT_TOKEN"))
    parser.add_argument("--ca-cert", default=os.environ.get("TTT_CA_CERT"),
                        help="PEM file of the CA that signed an https:// server's certificate")
    parser.add_argument("--name", help="simulation name (default: the directory's)")
    parser.add_argument("--spec", type=pathlib.Path, help="job spec (default: {})")
    parser.add_argument("--png", default="eta2.png", help="where to save the plot")
    args = parser.parse_args()
    if not args.token:
        sys.exit("no token: pass --token or set TTT_TOKEN (`ttt token create NAME` prints one)")

    client = Client(args.url, args.token, verify=args.ca_cert)

    # 1. The simulation: what the Gadget headers do not carry, from the manifest (its softening
    #    and spectrum). The cosmology is left out on purpose: the headers have it.
    sim = client.create_simulation(args.name or args.run.resolve().name, manifest=args.run)
    print(f"simulation {sim['id']}: {sim['name']}")

    # 2. The snapshots, streamed from disk, each under the label of its redshift (z50, z3, …).
    manifest = json.loads((args.run / "manifest.json").read_text())
    files = {redshift_label(o["redshift"]): args.run / o["file"] for o in manifest["outputs"]}
    for row in client.upload(sim, files, progress=False).itertuples():
        print(f"  {pathlib.Path(row.path).name} -> {row.label} ({row.bytes} bytes)")

    # 3. A job: the spec of `ttt analyze --spec`; the simulation fills in the rest. The wait
    #    shows the job's stage on stderr.
    job = client.submit(sim, args.spec)
    job = client.wait(job)
    print(f"  job {job['id']}: {job['status']}")

    # 4. Table 1: spin amplitude ratios.
    print(
        f"\n{'comparison':10} {'method':24} {'z':>5} {'stop':>5} {'n':>4} "
        f"{'mean':>6} {'median':>6} {'scatter':>7}"
    )

    def fmt(v):
        return "-" if missing(v) else f"{v:.2f}"

    for row in client.tables(job, "amplitude").to_dict("records"):
        stopping = "-" if missing(row["stopping"]) else row["stopping"]
        print(
            f"{row['comparison']:10} {row['method']:24} {row['z']:5g} "
            f"{stopping:>5} {row['n']:4} {fmt(row['mean']):>6} "
            f"{fmt(row['p50']):>6} {fmt(row['scatter']):>7}"
        )

    # 5. eta_2(r) for every variant of every correlation set (Figs 11 and 12).
    bins = client.correlations(job, statistic="eta2")
    if bins.empty:
        print("\nthis job measured no correlations: no plot")
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for (selection, variant), curve in bins.groupby(["selection", "variant"], sort=False):
        curve = curve[curve["eta2"].notna()]
        ax.errorbar(
            curve["r"],
            curve["eta2"],
            yerr=curve["eta2_error"].fillna(0.0),
            marker="o",
            capsize=2,
            label=f"{selection} {variant}",
        )
    ax.axhline(0.0, color="grey", lw=0.5)
    ax.set_xscale("log")
    ax.set_xlabel("r [Mpc/h]")
    ax.set_ylabel(r"$\eta_2(r)$")
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(args.png, dpi=150)
    print(f"\nsaved {args.png}")


if __name__ == "__main__":
    try:
        main()
    except TTTError as e:  # a refused request (its status and detail), or a failed job
        sys.exit(str(e))
