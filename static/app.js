// AMOS Curator keyboard shortcuts: each key clicks a button of the Review screen by its
// elem_id, and only while that screen is shown (a hidden button is never clicked). Keys typed
// into text fields and dropdowns are never shortcuts; radios and checkboxes give the keys back
// at once. While a view is loading, keys are refused, and visibly (the corner badge turns
// red and names the key for 2 s): a decision can only act on a view that was painted (the
// server also binds each decision to the view and version on screen); queueing it would
// decide a view nobody has seen.
(function () {
  const KEYS = {
    "a": "btn-accept", "r": "btn-reject", "t": "btn-train", "e": "btn-test",
    "u": "btn-undo", "j": "btn-next-view", "k": "btn-prev-view",
    ".": "btn-next-img", ",": "btn-prev-img", "ArrowRight": "btn-next-img",
    "ArrowLeft": "btn-prev-img", "o": "btn-cycle", "d": "btn-drop",
  };
  const CHOICE = ["radio", "checkbox", "button", "range"];
  let busyUntil = 0;  // keys are ignored until what is on screen changes (or 3 s pass)
  let busyToken = null;
  let refused = null, refusedUntil = 0;  // the last key refused while a view loaded
  function typing(el) {
    if (!el) return false;
    const tag = (el.tagName || "").toLowerCase();
    if (tag === "input" && CHOICE.indexOf((el.type || "").toLowerCase()) >= 0) return false;
    return tag === "input" || tag === "textarea" || tag === "select" || el.isContentEditable;
  }
  function reviewShown() {  // (not btn-accept: a dropped view hides it)
    const b = document.getElementById("btn-next-view");
    return !!(b && b.offsetParent !== null);
  }
  function help() {
    let box = document.getElementById("amos-help");
    if (box) { box.remove(); return; }
    box = document.createElement("div");
    box.id = "amos-help";
    box.innerHTML = "<b>Shortcuts</b> (Review screen)<br>a accept · r reject (with the chosen " +
      "reason) · t train · e test · u undo my last decision<br>j / k next / previous view · " +
      ". / , next / previous image · d drop image · o cycle overlay · ? this help" +
      "<br><small>press ? or Esc to close</small>";
    document.body.appendChild(box);
  }
  function indicator() {
    let badge = document.getElementById("amos-keys");
    if (!badge) {
      badge = document.createElement("div");
      badge.id = "amos-keys";
      document.body.appendChild(badge);
    }
    const on = reviewShown(), paused = typing(document.activeElement);
    const now = Date.now();
    badge.style.display = on ? "block" : "none";
    if (refused && now < refusedUntil) {
      badge.className = "refused";
      badge.textContent = "⌨ “" + refused + "” not taken: the next view is still loading";
      return;
    }
    badge.className = paused ? "paused" : (now < busyUntil ? "busy" : "armed");
    badge.textContent = paused ? "⌨ keys paused (typing)" :
      (now < busyUntil ? "⌨ loading…" : "⌨ keys on · ? for help");
  }
  setInterval(indicator, 250);
  document.addEventListener("click", function (ev) {
    const t = ev.target;
    if (t && t.tagName === "INPUT" && CHOICE.indexOf((t.type || "").toLowerCase()) >= 0) {
      setTimeout(function () { t.blur(); }, 0);  // give the keys back to the shortcuts
    }
  }, true);
  document.addEventListener("keydown", function (ev) {
    if (ev.ctrlKey || ev.metaKey || ev.altKey || typing(ev.target)) return;
    if (ev.key === "?" ) { help(); ev.preventDefault(); return; }
    if (ev.key === "Escape") { const b = document.getElementById("amos-help"); if (b) b.remove(); return; }
    const id = KEYS[ev.key];
    if (!id || !reviewShown()) return;
    ev.preventDefault();
    if (Date.now() < busyUntil) {  // the previous key's view is not painted yet: say so
      refused = ev.key; refusedUntil = Date.now() + 2000; indicator();
      return;
    }
    const el = document.getElementById(id);
    const button = el && (el.tagName === "BUTTON" ? el : el.querySelector("button"));
    if (button && button.offsetParent !== null) {
      busyUntil = Date.now() + 3000;
      busyToken = shownToken();
      button.click();
    }
  });
  // The view on screen changed: keys work again, and the address bar says what is shown
  // (?view=N&image=M&overlay=X), so a reload reopens it and Back / Forward walk the views.
  let lastQuery = null;
  function shownToken() {  // what is on screen: view, image, overlay and the view's version
    const mark = document.querySelector("#view-url [data-q]");
    return mark ? mark.getAttribute("data-q") + "#" + mark.getAttribute("data-v") : null;
  }
  function painted() {  // the images of the view on screen are decoded, not just requested
    return Array.from(document.querySelectorAll("#slider img, #single img"))
      .filter(function (i) { return i.offsetParent !== null; })
      .every(function (i) { return i.complete && i.naturalWidth > 0; });
  }
  function onShown() {
    if (busyUntil && shownToken() !== busyToken && painted()) busyUntil = 0;
    const mark = document.querySelector("#view-url [data-q]");
    if (!mark) return;
    const q = mark.getAttribute("data-q");
    if (q === lastQuery) return;
    const view = (q.match(/view=(\d+)/) || [])[1];
    const sameView = lastQuery && (lastQuery.match(/view=(\d+)/) || [])[1] === view;
    const url = window.location.pathname + "?" + q;
    if (fromHistory || sameView || lastQuery === null) history.replaceState({ q: q }, "", url);
    else history.pushState({ q: q }, "", url);
    fromHistory = false;
    lastQuery = q;
  }
  let fromHistory = false;
  window.addEventListener("popstate", function (ev) {
    const q = (ev.state && ev.state.q) || window.location.search.slice(1);
    const view = (q.match(/view=(\d+)/) || [])[1];
    if (view) { fromHistory = true; openView(view, 0); }
  });
  new MutationObserver(function () { onShown(); }).observe(document.documentElement,
    { childList: true, subtree: true, characterData: true });
  document.addEventListener("load", onShown, true);  // an image decoded (load does not bubble)
})();

// The views grid (and the Train page's loss list) is one HTML payload; a click on a tile
// opens that view: its id goes into a hidden textbox, then a hidden button sends it to the
// server. Gradio renders a tab when it is first shown, so from another page the Views tab is
// opened first and the hand-over waits for its textbox.
function openView(id, tries, image) {
  const box = document.querySelector("#open-view textarea, #open-view input");
  if (!box) {
    if (tries === 0) {
      const tab = Array.from(document.querySelectorAll("button[role=tab]"))
        .find(function (b) { return b.textContent.trim() === "Views"; });
      if (tab) tab.click();
    }
    if (tries < 50) setTimeout(function () { openView(id, tries + 1, image); }, 100);
    return;
  }
  box.value = id + ":" + (image || "") + ":" + Date.now();
  box.dispatchEvent(new Event("input", { bubbles: true }));
  const btn = document.querySelector("#btn-open-view");
  setTimeout(function () { (btn.tagName === "BUTTON" ? btn : btn.querySelector("button")).click(); }, 0);
}

document.addEventListener("click", function (ev) {
  if (ev.target.closest && ev.target.closest(".amos-pick")) return;  // selection, not open
  const act = ev.target.closest && ev.target.closest(".amos-act");
  if (act) { gridSelect(act.dataset.act); return; }
  const pt = ev.target.closest && ev.target.closest(".amos-pt[data-view]");
  if (pt) { openView(pt.dataset.view, 0, pt.dataset.image); return; }
  const tile = ev.target.closest && ev.target.closest(".amos-tile, .amos-loss-row");
  if (tile) { openView(tile.dataset.view, 0); return; }
  // an in-app link (`?view=N[&image=M]`, the Overview's "open the first one", a same-place
  // link) opens that view in this tab: a new tab would be a full app load
  const a = ev.target.closest && ev.target.closest("a[href]");
  const href = a && a.getAttribute("href");
  const link = href && href.match(/^\?view=(\d+)/);
  if (link && !ev.ctrlKey && !ev.metaKey && !ev.shiftKey && ev.button === 0) {
    ev.preventDefault();
    openView(link[1], 0);
  }
});

// The reviewer's name lives in this browser (localStorage, shared by its tabs and kept over
// reloads and server restarts): read when the app loads, written when it changes.
const REVIEWER_KEY = "amos-reviewer";
function storedReviewer() {
  try { return localStorage.getItem(REVIEWER_KEY) || ""; } catch (e) { return ""; }
}
function keepReviewer(name) {
  try { if (name && name.trim()) localStorage.setItem(REVIEWER_KEY, name.trim().slice(0, 40)); }
  catch (e) { /* storage refused (private mode): the name lasts for this page only */ }
}

// Grid triage: the ticked tiles are the selection the bulk buttons act on. Each tile carries
// the version it was drawn at, so a bulk decision never overrides a newer one unseen.
let lastPicked = null;
function gridTiles() { return Array.from(document.querySelectorAll("#grid .amos-tile")); }
function publishSelection() {
  const picked = gridTiles().filter(function (t) { return t.querySelector("input").checked; });
  picked.forEach(function (t) { t.classList.add("picked"); });
  gridTiles().forEach(function (t) { if (!t.querySelector("input").checked) t.classList.remove("picked"); });
  const box = document.querySelector("#grid-selection textarea, #grid-selection input");
  if (box) {
    box.value = JSON.stringify(picked.map(function (t) {
      return [Number(t.dataset.view), Number(t.dataset.version)]; }));
    box.dispatchEvent(new Event("input", { bubbles: true }));
  }
  const n = document.getElementById("amos-picked");
  if (n) n.textContent = picked.length + " selected";
}
function gridSelect(how) {
  gridTiles().forEach(function (t) { t.querySelector("input").checked = how === "page"; });
  publishSelection();
}
document.addEventListener("change", function (ev) {
  const pick = ev.target.closest && ev.target.closest(".amos-pick");
  if (!pick) return;
  const tiles = gridTiles(), tile = pick.closest(".amos-tile"), i = tiles.indexOf(tile);
  if (ev.target.shiftKey || (window.amosShift && lastPicked !== null)) {
    const a = Math.min(lastPicked, i), b = Math.max(lastPicked, i);
    for (let k = a; k <= b; k++) tiles[k].querySelector("input").checked = ev.target.checked;
  }
  lastPicked = i;
  publishSelection();
});
document.addEventListener("mousedown", function (ev) { window.amosShift = ev.shiftKey; }, true);
// keyboard in the grid: arrows move between tiles, Enter opens, Space ticks
document.addEventListener("keydown", function (ev) {
  const tile = document.activeElement && document.activeElement.closest &&
    document.activeElement.closest("#grid .amos-tile");
  if (!tile) return;
  const tiles = gridTiles(), i = tiles.indexOf(tile);
  const perRow = Math.max(1, Math.round(tile.parentElement.clientWidth / tile.offsetWidth));
  const step = { ArrowRight: 1, ArrowLeft: -1, ArrowDown: perRow, ArrowUp: -perRow }[ev.key];
  if (step) {
    const next = tiles[Math.min(tiles.length - 1, Math.max(0, i + step))];
    next.focus(); ev.preventDefault(); ev.stopPropagation();
  } else if (ev.key === "Enter") {
    openView(tile.dataset.view, 0); ev.preventDefault();
  } else if (ev.key === " ") {
    const box = tile.querySelector("input");
    box.checked = !box.checked; lastPicked = i; publishSelection(); ev.preventDefault();
  }
}, true);

// the camera detail opens below the grid: bring it into view when it changes
new MutationObserver(function (records) {
  const d = document.getElementById("camera-detail");
  if (d && records.some(function (r) { return d.contains(r.target); }) && d.textContent.trim())
    d.scrollIntoView({ behavior: "smooth", block: "start" });
}).observe(document.documentElement, { childList: true, subtree: true, characterData: true });
