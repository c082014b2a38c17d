"""The script the guard adds to the dashboard's page (see :mod:`guider_viz.dashboard.keyboard`).

``__KEYS__``, ``__MOVES__``, ``__HELP__``, ``__ACTION__``, ``__HEADER__``, ``__ATTRIBUTE__``,
``__ANNOTATOR_ATTRIBUTE__`` and ``__COOKIE__`` are replaced by JSON values when the channel is made.
"""

SCRIPT_TEMPLATE = r"""
(() => {
  "use strict";
  const KEYS = new Set(__KEYS__);
  const MOVES = new Set(__MOVES__);
  const HELP = __HELP__;
  const ACTION = __ACTION__;
  const HEADER = __HEADER__;
  const ATTRIBUTE = __ATTRIBUTE__;
  const ANNOTATOR_ATTRIBUTE = __ANNOTATOR_ATTRIBUTE__;
  const COOKIE = __COOKIE__;
  const PLOT_TITLE = "p_k(t)";
  let queue = Promise.resolve();
  let newest = null;  // the newest request, until it is sent

  function tabId() {
    const marker = document.querySelector("[" + ATTRIBUTE + "]");
    return marker ? marker.getAttribute(ATTRIBUTE) : null;
  }

  // Requests go one at a time, in order; each resolves with the server's answer. Presses of a move key
  // that arrive while the request before them waits join it as a count (one seek, however fast the keys).
  function send(params) {
    const tab = tabId();
    if (tab === null) return Promise.resolve(null);
    if (MOVES.has(params.key) && newest !== null && !newest.sent && newest.params.key === params.key) {
      newest.params.count = String(Number(newest.params.count || "1") + 1);
      return newest.done;
    }
    const entry = {params: Object.assign({tab: tab}, params), sent: false};
    entry.done = queue.then(() => {
      entry.sent = true;
      const query = new URLSearchParams(entry.params);
      return fetch(ACTION + "?" + query.toString(), {
        headers: {[HEADER]: "1"}, credentials: "same-origin", cache: "no-store"})
        .then((r) => r.text()).catch((e) => String(e));
    });
    queue = entry.done;
    newest = entry;
    return entry.done;
  }

  function typing(el) {
    if (!el || !el.tagName) return false;
    const tag = el.tagName.toLowerCase();
    if (tag === "textarea" || tag === "select" || el.isContentEditable) return true;
    if (tag !== "input" || el.readOnly) return false;  // a dropdown's read-only input is no text field
    const type = (el.getAttribute("type") || "text").toLowerCase();
    return !["checkbox", "radio", "button", "submit", "reset", "range", "color", "file"].includes(type);
  }

  function keyName(e) {
    if (e.ctrlKey || e.metaKey || e.altKey) return null;
    if (e.key === " " || e.code === "Space") return "space";
    if (e.key === "ArrowLeft") return e.shiftKey ? "shift+left" : "left";
    if (e.key === "ArrowRight") return e.shiftKey ? "shift+right" : "right";
    if (e.key === "?") return "?";
    if (e.key === "Escape") return "escape";
    return e.key.length === 1 ? e.key.toLowerCase() : null;
  }

  // -- help overlay ---------------------------------------------------------------------------
  let help = null;
  function toggleHelp(show) {
    if (help === null) {
      help = document.createElement("div");
      help.id = "guider-viz-help";
      help.setAttribute("role", "dialog");
      help.setAttribute("aria-label", "keyboard shortcuts");
      help.style.cssText = "position:fixed;left:24px;top:24px;z-index:100000;background:rgba(20,20,20,0.92);" +
        "color:#fff;font:14px/1.5 system-ui,sans-serif;padding:16px 20px;border-radius:8px;max-width:440px";
      const title = document.createElement("div");
      title.style.cssText = "font-weight:600;margin-bottom:8px";
      title.textContent = "Keyboard shortcuts (not while typing in a field)";
      help.appendChild(title);
      const table = document.createElement("table");
      for (const row of HELP) {
        const tr = document.createElement("tr");
        const k = document.createElement("td");
        k.style.cssText = "padding-right:16px;font-family:monospace;white-space:nowrap";
        k.textContent = row.keys;
        const h = document.createElement("td");
        h.textContent = row.help;
        tr.append(k, h);
        table.appendChild(tr);
      }
      help.appendChild(table);
      const foot = document.createElement("div");
      foot.style.cssText = "margin-top:8px;opacity:0.8";
      foot.textContent = "Click or drag in a p_k(t) plot to move the playhead. Esc or ? closes this.";
      help.appendChild(foot);
      help.hidden = true;
      document.body.appendChild(help);
    }
    help.hidden = show === undefined ? !help.hidden : !show;
  }

  window.addEventListener("keydown", (e) => {
    if (typing(e.target)) return;
    const name = keyName(e);
    if (name === null) return;
    if (name === "?" || (name === "escape" && help !== null && !help.hidden)) {
      toggleHelp(name === "?" ? undefined : false);
    } else if (KEYS.has(name)) {
      if (!e.repeat || name !== "space") send({key: name});
    } else {
      return;
    }
    e.preventDefault();
    e.stopPropagation();
  }, true);
  // A focused button would take space's keyup as a click.
  window.addEventListener("keyup", (e) => {
    if (!typing(e.target) && keyName(e) === "space") { e.preventDefault(); e.stopPropagation(); }
  }, true);

  // -- the belief plots as a timeline ---------------------------------------------------------
  function plotUnder(target) {
    const over = target && target.closest ? target.closest(".u-over") : null;
    const root = over ? over.closest(".uplot") : null;
    const title = root ? root.querySelector(".u-title") : null;
    if (!title || !title.textContent.startsWith(PLOT_TITLE)) return null;
    return {over: over, title: title.textContent};
  }
  let dragging = null;
  let pending = false;
  let latest = null;
  function sendPlot() {
    if (pending || latest === null) return;
    const params = latest;
    latest = null;
    pending = true;
    send(params).then(() => { pending = false; sendPlot(); });
  }
  function at(plot, e) {
    const box = plot.over.getBoundingClientRect();
    const x = Math.min(Math.max((e.clientX - box.left) / Math.max(box.width, 1), 0), 1);
    latest = {plot: plot.title, x: x.toFixed(5)};
    sendPlot();
  }
  window.addEventListener("pointerdown", (e) => {
    const plot = plotUnder(e.target);
    if (plot === null || e.button !== 0) return;
    dragging = plot;
    at(plot, e);
  }, true);
  window.addEventListener("pointermove", (e) => { if (dragging !== null) at(dragging, e); }, true);
  window.addEventListener("pointerup", () => { dragging = null; }, true);

  // -- the annotator chosen in this tab (the server validated it) is kept for the browser's next tabs --------
  let kept = null;
  function keepAnnotator() {
    const marker = document.querySelector("[" + ANNOTATOR_ATTRIBUTE + "]");
    const name = marker ? marker.getAttribute(ANNOTATOR_ATTRIBUTE) : null;
    if (name === null || name === kept) return;
    kept = name;
    const secure = window.location.protocol === "https:" ? "; Secure" : "";
    document.cookie = COOKIE + "=" + encodeURIComponent(name) + "; Path=/; SameSite=Strict; Max-Age=31536000" + secure;
  }
  const watchAnnotator = () => new MutationObserver(keepAnnotator).observe(
    document.body, {childList: true, subtree: true, attributes: true, attributeFilter: [ANNOTATOR_ATTRIBUTE]});
  if (document.body) watchAnnotator(); else document.addEventListener("DOMContentLoaded", watchAnnotator);

  // -- deep links: ?recording=NAME&step=N ---------------------------------------------------
  const link = new URLSearchParams(window.location.search);
  if (link.get("recording")) {
    const opened = () => {
      if (tabId() === null) return false;
      send({open: "1", recording: link.get("recording"), step: link.get("step") || ""});
      return true;
    };
    if (!opened()) {
      const watch = new MutationObserver(() => { if (opened()) watch.disconnect(); });
      const start = () => watch.observe(document.body, {childList: true, subtree: true});
      if (document.body) start(); else document.addEventListener("DOMContentLoaded", start);
    }
  }
})();
"""
