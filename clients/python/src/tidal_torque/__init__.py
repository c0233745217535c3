"""Python client of the tidal-torque service (``ttt serve``, API v1).

Tests linear tidal-torque theory (Porciani, Dekel & Hoffman 2002, MNRAS 332, 325) on N-body
simulations from Python: create a simulation, upload its snapshots (resumably), submit a job,
wait for it, and read its tables, per-halo records and correlations as pandas DataFrames and
its figures as SVG or PNG. A peer of ``ttt remote``::

    from tidal_torque import Client

    client = Client()                      # TTT_URL and TTT_TOKEN from the environment
    sim = client.create_simulation("run7", manifest="run7/manifest.json")
    client.upload(sim, "run7")             # again after an interruption: it resumes
    job = client.wait(client.submit(sim))  # raises JobFailed with the job's error
    table1 = client.tables(job, "amplitude")
    haloes = client.haloes(job)
    client.figure(job, "eta2", "eta2.svg")
"""

from .client import Client, manifest_fields, register_label
from .errors import JobFailed, RegistrationFailed, TTTError
from .files import redshift_label

__all__ = [
    "Client",
    "JobFailed",
    "RegistrationFailed",
    "TTTError",
    "manifest_fields",
    "redshift_label",
    "register_label",
]
__version__ = "0.1.0"
