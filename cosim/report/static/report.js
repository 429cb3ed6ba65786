(function () {
  "use strict";
  const table = document.getElementById("summary");
  const body = table.tBodies[0];
  function key(td) {
    if (td.hasAttribute("data-num")) {
      const v = td.getAttribute("data-num");
      return v === "" ? null : parseFloat(v);
    }
    const v = td.getAttribute("data-text");
    return v === "" ? null : v;
  }
  table.querySelectorAll("th").forEach(th => {
    const sort = () => {
      const col = Number(th.dataset.col);
      const asc = th.getAttribute("aria-sort") !== "ascending";
      table.querySelectorAll("th").forEach(h => h.removeAttribute("aria-sort"));
      th.setAttribute("aria-sort", asc ? "ascending" : "descending");
      const rows = Array.from(body.rows);
      rows.sort((a, b) => {
        const x = key(a.cells[col]), y = key(b.cells[col]);
        if (x === null || y === null) return (x === null) - (y === null);
        const c = typeof x === "number" ? x - y : String(x).localeCompare(String(y));
        return asc ? c : -c;
      });
      rows.forEach(r => body.appendChild(r));
    };
    th.addEventListener("click", sort);
    th.addEventListener("keydown", e => { if (e.key === "Enter") sort(); });
  });
  function load(d) {
    d.querySelectorAll("[data-src]").forEach(el => {
      if (!el.getAttribute("src")) el.setAttribute("src", el.dataset.src);
    });
  }
  document.querySelectorAll("details.run").forEach(d =>
    d.addEventListener("toggle", () => { if (d.open) load(d); }));
  function openHash() {
    const d = document.getElementById(decodeURIComponent(location.hash.slice(1)));
    if (d && d.tagName === "DETAILS") { d.open = true; load(d); }
  }
  window.addEventListener("hashchange", openHash);
  openHash();
})();
