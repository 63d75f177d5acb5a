// The leaderboard site's only script: sort a table by any column, filter by benchmark and family.
(function () {
  "use strict";

  function cellValue(row, index, type) {
    var cell = row.children[index];
    var raw = cell ? cell.getAttribute("data-value") : "";
    if (type === "number") {
      return raw === "" || raw === null ? null : parseFloat(raw);
    }
    return raw || "";
  }

  function sortBy(table, index, type) {
    var header = table.tHead.rows[0].children[index];
    var ascending = header.getAttribute("aria-sort") !== "ascending";
    Array.prototype.forEach.call(table.tHead.rows[0].children, function (th) { th.removeAttribute("aria-sort"); });
    header.setAttribute("aria-sort", ascending ? "ascending" : "descending");
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = cellValue(a, index, type), y = cellValue(b, index, type);
      if (x === null && y === null) { return 0; }
      if (x === null) { return 1; }  // a missing cell goes last, whichever the direction
      if (y === null) { return -1; }
      var order = type === "number" ? x - y : String(x).localeCompare(String(y));
      return ascending ? order : -order;
    });
    rows.forEach(function (row) { body.appendChild(row); });
  }

  function filter() {
    var unit = document.getElementById("unit-filter").value;
    var family = document.getElementById("family-filter").value;
    document.querySelectorAll("section.board").forEach(function (section) {
      section.classList.toggle("hidden", unit !== "" && section.getAttribute("data-unit") !== unit);
      section.querySelectorAll("tbody tr").forEach(function (row) {
        row.classList.toggle("hidden", family !== "" && row.getAttribute("data-family") !== family);
      });
    });
  }

  document.querySelectorAll("table.sortable").forEach(function (table) {
    Array.prototype.forEach.call(table.tHead.rows[0].children, function (th, index) {
      th.querySelector("button").addEventListener("click", function () {
        sortBy(table, index, th.getAttribute("data-type"));
      });
    });
  });
  ["unit-filter", "family-filter"].forEach(function (id) {
    var select = document.getElementById(id);
    if (select) { select.addEventListener("change", filter); }
  });
}());
