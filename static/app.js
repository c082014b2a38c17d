// guider-viz trial browser: table sorting and filtering, evaluation jobs with progress, the label form.
// Vanilla JavaScript over the REST API (/api); every page works without it except these controls.
"use strict";

// -- sortable tables: <th data-sort="num|text">; a cell may carry its sort key in data-value --------------------
function sortKey(row, column, numeric) {
  const cell = row.cells[column];
  const raw = cell ? (cell.dataset.value ?? cell.textContent.trim()) : "";
  if (!numeric) return raw.toLowerCase();
  const value = parseFloat(raw);
  return Number.isNaN(value) ? null : value;
}

function sortTable(table, header) {
  const column = header.cellIndex;
  const numeric = header.dataset.sort === "num";
  const ascending = header.getAttribute("aria-sort") !== "ascending";
  table.querySelectorAll("th[aria-sort]").forEach((th) => th.removeAttribute("aria-sort"));
  header.setAttribute("aria-sort", ascending ? "ascending" : "descending");
  const body = table.tBodies[0];
  const rows = Array.from(body.rows);
  rows.sort((a, b) => {
    const x = sortKey(a, column, numeric);
    const y = sortKey(b, column, numeric);
    if (x === y) return 0;
    if (x === null || x === "") return 1; // empty cells last, either way
    if (y === null || y === "") return -1;
    return (x < y ? -1 : 1) * (ascending ? 1 : -1);
  });
  rows.forEach((row) => body.appendChild(row));
}

document.querySelectorAll("table.sortable th[data-sort]").forEach((header) => {
  header.tabIndex = 0;
  const table = header.closest("table");
  header.addEventListener("click", () => sortTable(table, header));
  header.addEventListener("keydown", (event) => {
    if (event.key === "Enter" || event.key === " ") {
      event.preventDefault();
      sortTable(table, header);
    }
  });
});

// -- filters: <input data-filter="TABLE_ID"> hides the rows that do not contain the text -------------------------
document.querySelectorAll("input[data-filter]").forEach((input) => {
  const table = document.getElementById(input.dataset.filter);
  input.addEventListener("input", () => {
    const query = input.value.trim().toLowerCase();
    Array.from(table.tBodies[0].rows).forEach((row) => {
      row.hidden = query !== "" && !row.textContent.toLowerCase().includes(query);
    });
  });
});

// -- selects that submit their form on change (the server filters by them) ---------------------------------------
document.querySelectorAll("select[data-autosubmit]").forEach((select) => {
  select.addEventListener("change", () => select.form.submit());
});

// -- API calls ---------------------------------------------------------------------------------------------------
async function api(method, url, body) {
  const options = { method, headers: { Accept: "application/json" } };
  if (body !== undefined) {
    options.headers["Content-Type"] = "application/json";
    options.body = JSON.stringify(body);
  }
  const response = await fetch(url, options);
  const data = await response.json().catch(() => ({ error: `${response.status} ${response.statusText}` }));
  if (!response.ok) throw new Error(data.error || `${response.status} ${response.statusText}`);
  return data;
}

function setStatus(element, text, failed = false) {
  element.textContent = text;
  element.classList.toggle("failed", failed);
}

// -- evaluations: start a job, show its progress, reload when it is done -----------------------------------------
function watchJob(form, job) {
  const progress = form.querySelector("progress");
  const status = form.querySelector(".status");
  progress.hidden = false;
  const poll = async () => {
    try {
      job = await api("GET", `/api/evaluations/${job.id}`);
    } catch (error) {
      setStatus(status, error.message, true);
      return;
    }
    progress.value = job.progress.fraction;
    const current = job.progress.current ? ` · ${job.progress.current}` : "";
    setStatus(status, `${job.state}: ${job.progress.done}/${job.progress.total} recordings${current}`);
    if (job.state === "queued" || job.state === "running") {
      window.setTimeout(poll, 700);
      return;
    }
    const problems = job.errors.map((e) => `${e.recording}: ${e.error}`).join("; ");
    if (job.state === "failed") {
      setStatus(status, `failed: ${problems}`, true);
      form.querySelector("button").disabled = false;
    } else {
      setStatus(status, problems ? `done with errors: ${problems}` : "done", Boolean(problems));
      window.setTimeout(() => window.location.reload(), problems ? 2500 : 300);
    }
  };
  poll();
}

document.querySelectorAll("form[data-evaluate]").forEach((form) => {
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const status = form.querySelector(".status");
    const estimators = Array.from(form.querySelectorAll("input[name=estimator]:checked")).map((i) => i.value);
    if (estimators.length === 0) {
      setStatus(status, "choose at least one estimator", true);
      return;
    }
    let ids = form.dataset.recordings.split(",").filter((id) => id);
    const listed = form.dataset.listedIn && document.getElementById(form.dataset.listedIn);
    if (listed) {  // only the trials the filter shows
      const shown = new Set(Array.from(listed.tBodies[0].rows).filter((r) => !r.hidden).map((r) => r.dataset.id));
      ids = ids.filter((id) => shown.has(id));
      if (ids.length === 0) {
        setStatus(status, "no trials listed: clear the filter", true);
        return;
      }
    }
    const button = form.querySelector("button");
    button.disabled = true;
    try {
      const job = await api("POST", "/api/evaluations", { recordings: ids, estimators, mode: form.elements.mode.value });
      watchJob(form, job);
    } catch (error) {
      setStatus(status, error.message, true);
      button.disabled = false;
    }
  });
});

// -- the label form: PATCH the fields that changed; times are typed as seconds since the recording's start -------
function nanoseconds(seconds, startNs) {
  // Exact: whole seconds and the fraction (to 9 digits) are added as integers, never as floats.
  const match = /^\s*(\d+)(?:\.(\d{0,9})\d*)?\s*$/.exec(seconds);
  if (!match) throw new Error(`"${seconds}" is not a number of seconds`);
  const fraction = (match[2] || "").padEnd(9, "0");
  return (BigInt(startNs) + BigInt(match[1]) * 1000000000n + BigInt(fraction)).toString();
}

document.querySelectorAll("form[data-labels]").forEach((form) => {
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const status = form.querySelector(".status");
    const body = {};
    try {
      for (const input of form.querySelectorAll("input")) {
        if (input.value === input.defaultValue) continue;
        const value = input.value.trim();
        if (value === "") body[input.name] = null;
        else body[input.name] = input.name === "name" ? value : nanoseconds(value, form.dataset.startNs);
      }
    } catch (error) {
      setStatus(status, error.message, true);
      return;
    }
    if (Object.keys(body).length === 0) {
      setStatus(status, "nothing changed");
      return;
    }
    try {
      await api("PATCH", form.dataset.labels, body);
      setStatus(status, "saved");
      window.location.reload();
    } catch (error) {
      setStatus(status, error.message, true);
    }
  });
});
