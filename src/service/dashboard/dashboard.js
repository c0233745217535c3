// Live status for the dashboard: polls the API's own job routes (the session cookie
// authenticates reads) and updates the rows and bars in place; a job page reloads once its
// job has finished, to show the tables and figures.
"use strict";

const FINISHED = ["succeeded", "failed", "cancelled"];

function updateRow(row, job) {
  const status = row.querySelector(".status");
  if (status) {
    status.textContent = job.status;
    status.className = "status status-" + job.status;
  }
  const bar = row.querySelector("progress");
  if (bar) bar.value = job.status === "succeeded" ? 1 : (job.fraction || 0);
  const stage = row.querySelector(".stage");
  if (stage) stage.textContent = job.stage || "";
  row.dataset.status = job.status;
}

async function pollOverview(table) {
  try {
    const response = await fetch("/v1/jobs?limit=200", { credentials: "same-origin" });
    if (!response.ok) return;
    const page = await response.json();
    let appeared = false;
    for (const job of page.items) {
      const row = table.querySelector(`tr[data-job="${job.id}"]`);
      if (!row) { appeared = true; continue; }
      const was = row.dataset.status;
      updateRow(row, job);
      if (was !== job.status && job.status === "succeeded") appeared = true;
    }
    // A new job, or one that can now be compared: redraw the page.
    if (appeared) window.location.reload();
  } catch (e) { /* the next poll retries */ }
}

async function pollJob(marker) {
  try {
    const response = await fetch(`/v1/jobs/${marker.dataset.job}`, { credentials: "same-origin" });
    if (!response.ok) return;
    const job = await response.json();
    const facts = document.querySelector("table.facts");
    if (facts) updateRow(facts, job);
    marker.textContent = job.status;
    if (FINISHED.includes(job.status)) window.location.reload();
  } catch (e) { /* the next poll retries */ }
}

document.addEventListener("DOMContentLoaded", () => {
  const jobs = document.getElementById("jobs");
  if (jobs) {
    setInterval(() => pollOverview(jobs), 2000);
  }
  const marker = document.getElementById("job-status");
  if (marker && !FINISHED.includes(marker.dataset.status)) {
    setInterval(() => pollJob(marker), 2000);
  }
});
