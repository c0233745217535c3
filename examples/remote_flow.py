#!/usr/bin/env python3
"""The ttt service from Python: a `ttt synth` run in, Table 1 and an eta_2(r) plot out.

Creates a simulation with the run's softening and spectrum (from its manifest.json), uploads
each snapshot under its redshift's label, submits a job, polls it, prints Table 1's rows and
plots eta_2(r) for every correlation variant.

    python3 remote_flow.py RUN_DIR [--url URL] [--token TOKEN] [--ca-cert FILE] [--spec SPEC.json]
                           [--png OUT]

URL, TOKEN and the CA file default to the environment's TTT_URL, TTT_TOKEN and TTT_CA_CERT. An
https:// server's certificate is checked against requests' trusted CAs, or the CA file's.
"""

import argparse
import json
import os
import pathlib
import sys
import time

import matplotlib

matplotlib.use("Agg")  # no display needed: the plot goes to a PNG
import matplotlib.pyplot as plt
import requests


def check(response):
    """The JSON of a reply, or exit with the problem's detail (every error is problem+json)."""
    if response.status_code >= 400:
        try:
            detail = response.json().get("detail", response.text)
        except ValueError:
            detail = response.text
        sys.exit(f"{response.request.method} {response.url}: HTTP {response.status_code}: {detail}")
    return response.json()


def label(z):
    """The label `ttt demo` gives a redshift: z50, z3, z1.2, z0.6, z0."""
    return "z" + f"{z:.1f}".rstrip("0").rstrip(".")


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

    api = requests.Session()
    api.headers["Authorization"] = f"Bearer {args.token}"
    if args.ca_cert:
        api.verify = args.ca_cert
    base = args.url.rstrip("/")

    # 1. The simulation: what the Gadget headers do not carry. The cosmology is left out on
    #    purpose: the headers have it.
    manifest = json.loads((args.run / "manifest.json").read_text())
    spectrum = {k: manifest["params"]["spectrum"][k] for k in ("transfer", "gamma", "n", "sigma8")}
    sim = check(api.post(f"{base}/v1/simulations", json={
        "name": args.name or args.run.resolve().name,
        "softening": manifest["softening_mpc_h"],
        "spectrum": spectrum,
    }))
    print(f"simulation {sim['id']}: {sim['name']}")

    # 2. The snapshots, streamed from disk (requests sends an open file without reading it whole).
    for output in manifest["outputs"]:
        path = args.run / output["file"]
        with path.open("rb") as body:
            reply = check(api.put(
                f"{base}/v1/simulations/{sim['id']}/snapshots/{label(output['redshift'])}",
                data=body, headers={"Content-Type": "application/octet-stream"}))
        print(f"  {path.name} -> {reply['label']} ({reply['bytes']} bytes)")

    # 3. A job: the spec of `ttt analyze --spec`; the simulation fills in the rest.
    spec = json.loads(args.spec.read_text()) if args.spec else {}
    job = check(api.post(f"{base}/v1/jobs", json={"simulation": sim["id"], "spec": spec}))
    while job["status"] in ("queued", "running"):
        fraction = job.get("fraction") or 0.0
        print(f"\r  job {job['id']}: {job['status']} {job.get('stage') or '':12} {fraction:4.0%}",
              end="", flush=True)
        time.sleep(1)
        job = check(api.get(f"{base}/v1/jobs/{job['id']}"))
    print(f"\r  job {job['id']}: {job['status']}" + " " * 30)
    if job["status"] != "succeeded":
        sys.exit(f"job {job['id']} {job['status']}: {job.get('error')}")
    results = f"{base}/v1/jobs/{job['id']}"

    # 4. Table 1: spin amplitude ratios.
    print(f"\n{'comparison':10} {'method':24} {'z':>5} {'stop':>5} {'n':>4} "
          f"{'mean':>6} {'median':>6} {'scatter':>7}")
    fmt = lambda v: "-" if v is None else f"{v:.2f}"
    for row in check(api.get(f"{results}/tables/amplitude")):
        print(f"{row['comparison']:10} {row['method']:24} {row['z']:5g} "
              f"{row['stopping'] or '-':>5} {row['n']:4} {fmt(row['mean']):>6} "
              f"{fmt(row['p50']):>6} {fmt(row['scatter']):>7}")

    # 5. eta_2(r) for every variant of every correlation set (Figs 11 and 12).
    correlations = check(api.get(f"{results}/correlations", params={"statistic": "eta2"}))
    if not correlations or not correlations["sets"]:
        print("\nthis job measured no correlations: no plot")
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for corr in correlations["sets"]:
        for variant in corr["variants"]:
            bins = [b for b in variant["bins"] if b.get("eta2") is not None]
            ax.errorbar([b["r"] for b in bins], [b["eta2"] for b in bins],
                        yerr=[b.get("eta2_error") or 0.0 for b in bins],
                        marker="o", capsize=2, label=f"{corr['selection']} {variant['name']}")
    ax.axhline(0.0, color="grey", lw=0.5)
    ax.set_xscale("log")
    ax.set_xlabel("r [Mpc/h]")
    ax.set_ylabel(r"$\eta_2(r)$")
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(args.png, dpi=150)
    print(f"\nsaved {args.png}")


if __name__ == "__main__":
    main()
