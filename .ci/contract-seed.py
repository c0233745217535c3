"""Seeds a fresh `ttt serve` for the contract check: a simulation with the GADGET-4 fixture's
six snapshots and one finished job. Arguments: the base URL and a token."""
import json
import sys
import time
import urllib.request

url, token = sys.argv[1], sys.argv[2]
FIXTURE = "tests/fixtures/gadget4-tcdm-32/format1/snapshot_{:03d}"
LABELS = ["z50", "z3", "z1.2", "z0.6", "z0.2", "z0"]


def call(method, path, body=None, content_type="application/json"):
    request = urllib.request.Request(
        url + path,
        data=body,
        method=method,
        headers={"Authorization": f"Bearer {token}", "Content-Type": content_type},
    )
    with urllib.request.urlopen(request, timeout=60) as response:
        return json.loads(response.read() or b"null")


sim = call("POST", "/v1/simulations", json.dumps({"name": "gadget4-tcdm-32"}).encode())["id"]
for i, label in enumerate(LABELS):
    with open(FIXTURE.format(i), "rb") as f:
        call("PUT", f"/v1/simulations/{sim}/snapshots/{label}", f.read(), "application/octet-stream")
spec = {"simulation": sim, "spec": {"haloes": {"softening": 0.011}}}
job = call("POST", "/v1/jobs", json.dumps(spec).encode())["id"]
deadline = time.time() + 120
while True:
    status = call("GET", f"/v1/jobs/{job}")["status"]
    if status == "succeeded":
        break
    if status in ("failed", "cancelled") or time.time() > deadline:
        sys.exit(f"the seed job ended {status}")
    time.sleep(0.1)
print(f"seeded simulation {sim} and job {job}")
