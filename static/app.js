// AMOS Curator keyboard shortcuts: each key clicks a button by its elem_id.
// Keys typed into text fields, dropdowns and other inputs are never shortcuts.
(function () {
  const KEYS = {
    "a": "btn-accept", "r": "btn-reject", "t": "btn-train", "e": "btn-test",
    "u": "btn-undo", "j": "btn-next-view", "k": "btn-prev-view",
    ".": "btn-next-img", ",": "btn-prev-img", "ArrowRight": "btn-next-img",
    "ArrowLeft": "btn-prev-img", "o": "btn-cycle", "d": "btn-drop",
  };
  function typing(el) {
    if (!el) return false;
    const tag = (el.tagName || "").toLowerCase();
    return tag === "input" || tag === "textarea" || tag === "select" || el.isContentEditable;
  }
  function help() {
    let box = document.getElementById("amos-help");
    if (box) { box.remove(); return; }
    box = document.createElement("div");
    box.id = "amos-help";
    box.innerHTML = "<b>Shortcuts</b><br>a accept · r reject (with the chosen reason) · " +
      "t train · e test · u undo my last decision<br>j / k next / previous view · " +
      ". / , next / previous image · d drop image · o cycle overlay · ? this help" +
      "<br><small>press ? or Esc to close</small>";
    document.body.appendChild(box);
  }
  document.addEventListener("keydown", function (ev) {
    if (ev.ctrlKey || ev.metaKey || ev.altKey || typing(ev.target)) return;
    if (ev.key === "?" ) { help(); ev.preventDefault(); return; }
    if (ev.key === "Escape") { const b = document.getElementById("amos-help"); if (b) b.remove(); return; }
    const id = KEYS[ev.key];
    if (!id) return;
    const el = document.getElementById(id);
    const button = el && (el.tagName === "BUTTON" ? el : el.querySelector("button"));
    if (button && button.offsetParent !== null) { button.click(); ev.preventDefault(); }
  });
})();

// The views grid (and the Train page's loss list) is one HTML payload; a click on a tile
// opens that view: its id goes into a hidden textbox, then a hidden button sends it to the
// server. Gradio renders a tab when it is first shown, so from another page the Views tab is
// opened first and the hand-over waits for its textbox.
function openView(id, tries) {
  const box = document.querySelector("#open-view textarea, #open-view input");
  if (!box) {
    if (tries === 0) {
      const tab = Array.from(document.querySelectorAll("button[role=tab]"))
        .find(function (b) { return b.textContent.trim() === "Views"; });
      if (tab) tab.click();
    }
    if (tries < 50) setTimeout(function () { openView(id, tries + 1); }, 100);
    return;
  }
  box.value = id + ":" + Date.now();
  box.dispatchEvent(new Event("input", { bubbles: true }));
  const btn = document.querySelector("#btn-open-view");
  setTimeout(function () { (btn.tagName === "BUTTON" ? btn : btn.querySelector("button")).click(); }, 0);
}

document.addEventListener("click", function (ev) {
  const tile = ev.target.closest && ev.target.closest(".amos-tile, .amos-loss-row");
  if (tile) openView(tile.dataset.view, 0);
});
