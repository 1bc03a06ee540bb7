// The dashboard's only script, served from /static (the Content-Security-Policy
// allows no inline code). Each part runs where its page's elements are.
(function () {
  'use strict';
  // Fleet: live filtering as you type (the form still works without JavaScript).
  function fleetFilter() {
    var q = document.getElementById('filter-q');
    if (!q) return;
    var rows = document.querySelectorAll('#fleet tbody tr[data-text]');
    var count = document.getElementById('shown-count');
    q.addEventListener('input', function () {
      var needle = q.value.trim().toLowerCase(), n = 0;
      rows.forEach(function (tr) {
        var hit = !needle || tr.dataset.text.indexOf(needle) >= 0;
        tr.style.display = hit ? '' : 'none';
        if (hit) n++;
      });
      count.textContent = n + ' shown';
    });
  }
  // RSU page: the weekly schedule editor (names are renumbered on submit).
  function scheduleEditor() {
    var form = document.getElementById('settings-form');
    if (!form) return;
    var body = document.querySelector('#schedule tbody');
    var tpl = document.getElementById('win-template');
    document.getElementById('add-window').addEventListener('click', function () {
      body.appendChild(tpl.content.cloneNode(true));
    });
    body.addEventListener('click', function (ev) {
      var button = ev.target.closest('button.remove-window');
      if (button) button.closest('tr').remove();
    });
    form.addEventListener('submit', function () {
      body.querySelectorAll('tr.win-row').forEach(function (tr, i) {
        tr.querySelectorAll('input').forEach(function (inp) {
          inp.name = inp.name.replace(/^w_[^_]+_/, 'w_' + i + '_');
        });
      });
    });
  }
  document.addEventListener('DOMContentLoaded', function () {
    fleetFilter();
    scheduleEditor();
  });
})();
