// The pages of the coordinator (docs/api.md, "Pages"): the job list (`/`) and one job
// (`/jobs/{id}`). They read the JSON API of docs/api.md with the client token the user
// typed, kept in this tab's sessionStorage and sent as `Authorization: Bearer` only;
// never in a URL, the page or a log. Without tokens (loopback) nothing is asked.
'use strict';

(() => {
  const TOKEN_KEY = 'drillid.client-token';
  const JOB_POLL_MS = 2000;
  const LIST_POLL_MS = 5000;
  const LIST_LIMIT = 25;
  const ACTIVE = new Set(['queued', 'running', 'analyzing']);
  const SVG_NS = 'http://www.w3.org/2000/svg';

  const $ = (id) => document.getElementById(id);

  // An element with text children (never HTML).
  function el(tag, props, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(props || {})) {
      if (v === null || v === undefined || v === false) continue;
      if (k === 'class') node.className = v;
      else if (k === 'text') node.textContent = v;
      else if (k in node && typeof v !== 'string') node[k] = v;
      else node.setAttribute(k, v);
    }
    for (const c of children) {
      if (c === null || c === undefined) continue;
      node.append(c instanceof Node ? c : String(c));
    }
    return node;
  }

  function svg(tag, attrs, text) {
    const node = document.createElementNS(SVG_NS, tag);
    for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, String(v));
    if (text !== undefined) node.textContent = text;
    return node;
  }

  // ---- the token -------------------------------------------------------------------

  function storedToken() {
    try {
      return sessionStorage.getItem(TOKEN_KEY);
    } catch (_) {
      return null;
    }
  }

  function storeToken(t) {
    try {
      if (t) sessionStorage.setItem(TOKEN_KEY, t);
      else sessionStorage.removeItem(TOKEN_KEY);
    } catch (_) {
      // Storage refused (private mode): the token lives for this page only.
    }
    memoryToken = t || null;
    $('forget').hidden = !t;
  }

  let memoryToken = null;
  const token = () => storedToken() || memoryToken;

  // The API refused the token (401), or it is the other kind's (403).
  class AuthError extends Error {}

  class ApiError extends Error {
    constructor(status, message) {
      super(message);
      this.status = status;
    }
  }

  async function api(path, options) {
    const headers = new Headers((options && options.headers) || {});
    const t = token();
    if (t) headers.set('Authorization', 'Bearer ' + t);
    const response = await fetch(path, {
      ...(options || {}),
      headers,
      cache: 'no-store',
      credentials: 'omit',
      redirect: 'error',
    });
    if (response.status === 401 || response.status === 403) {
      const body = await response.json().catch(() => null);
      const why = (body && body.error) || response.statusText;
      // A 403 that names the job's owner (another user's job cannot be cancelled) is
      // about the request, not the token: keep the token, show the message.
      if (response.status === 403 && body && body.detail && body.detail.owner) {
        throw new ApiError(403, why);
      }
      throw new AuthError(t ? `The token was not accepted (${response.status}): ${why}` : '');
    }
    return response;
  }

  async function apiJson(path, options) {
    const response = await api(path, options);
    const body = await response.json().catch(() => null);
    if (!response.ok) {
      throw new ApiError(response.status, (body && body.error) || `${response.status} ${response.statusText}`);
    }
    return body;
  }

  // Run `load`; on an auth error hide every datum, ask for the token, and run it again
  // once one is given.
  function guarded(load) {
    const form = $('auth');
    form.addEventListener('submit', (event) => {
      event.preventDefault();
      const input = $('token');
      const t = input.value.trim();
      input.value = '';
      if (!t) return;
      storeToken(t);
      form.hidden = true;
      $('auth-error').hidden = true;
      attempt();
    });
    $('forget').addEventListener('click', () => {
      storeToken(null);
      location.reload();
    });
    $('forget').hidden = !token();
    async function attempt() {
      try {
        await load();
      } catch (e) {
        handle(e);
      }
    }
    attempt();
  }

  function handle(e) {
    if (e instanceof AuthError) {
      stopPolling();
      clearData();
      if (e.message) {
        storeToken(null);
        $('auth-error').textContent = e.message;
        $('auth-error').hidden = false;
      }
      $('auth').hidden = false;
      $('token').focus();
      return;
    }
    showMessage(e instanceof ApiError ? e.message : `Cannot reach the coordinator: ${e.message}`, true);
  }

  function clearData() {
    $('content').hidden = true;
    for (const tbody of document.querySelectorAll('#content tbody')) tbody.replaceChildren();
    for (const id of ['curve', 'figures']) {
      const node = $(id);
      if (node) node.replaceChildren();
    }
    $('message').hidden = true;
  }

  // A sticky message answers something the user did (a refused cancel): the next poll
  // keeps it. Others (the coordinator unreachable) go at the next good poll.
  function showMessage(text, isError, sticky) {
    const m = $('message');
    m.textContent = text;
    m.className = isError ? 'message error' : 'message';
    m.hidden = !text;
    m.dataset.sticky = text && sticky ? '1' : '';
  }

  function clearMessage() {
    if (!$('message').dataset.sticky) showMessage('', false);
  }

  let pollTimer = null;
  function poll(fn, ms) {
    stopPolling();
    pollTimer = setTimeout(async () => {
      pollTimer = null;
      try {
        await fn();
      } catch (e) {
        handle(e);
        if (!(e instanceof AuthError)) poll(fn, ms);
      }
    }, ms);
  }
  function stopPolling() {
    if (pollTimer !== null) clearTimeout(pollTimer);
    pollTimer = null;
  }

  // ---- formatting ------------------------------------------------------------------

  const fmtDelta = (d) => (typeof d === 'number' && Number.isFinite(d) ? String(Number(d.toPrecision(6))) : '—');
  const fmtL = (v) => (typeof v === 'number' && Number.isFinite(v) ? v.toFixed(2) : '—');
  const fmtConv = (v) => (typeof v === 'number' && Number.isFinite(v) ? v.toExponential(3) : '—');
  const fmtTime = (s) => (typeof s === 'string' ? s.replace('T', ' ').replace(/\.\d+Z$/, 'Z') : '—');

  function stateBadge(state) {
    return el('span', { class: `state state-${state}`, text: state, 'data-state': state });
  }

  // "90 % set {0.05, 0.07}" or "90 % set 0.04 … 0.09 (6 values)".
  function confidenceText(set) {
    if (!set) return '—';
    const level = `${Math.round(set.level * 100)} %`;
    const ds = set.deltas || [];
    if (ds.length === 0) return `${level} set: empty`;
    if (ds.length <= 3) return `${level} set {${ds.map(fmtDelta).join(', ')}}`;
    const [lo, hi] = set.interval || [ds[0], ds[ds.length - 1]];
    return `${level} set ${fmtDelta(lo)} … ${fmtDelta(hi)} (${ds.length} values)`;
  }

  function progressCell(p) {
    const done = (p && p.realizations_done) || 0;
    const planned = (p && p.realizations_planned) || 0;
    const bar = el('progress', { max: Math.max(planned, 1), value: Math.min(done, Math.max(planned, 1)) });
    return [bar, el('span', { text: `${done} / ${planned}` })];
  }

  function cell(label, ...children) {
    return el('td', { 'data-label': label }, ...children);
  }

  // ---- the job list ----------------------------------------------------------------

  async function loadList() {
    const params = new URLSearchParams(location.search);
    const limit = params.get('limit') || String(LIST_LIMIT);
    const after = params.get('after');
    // Newest first (docs/api.md, "Pages"); `after` pages on to the older ones.
    const query = new URLSearchParams({ limit, order: 'newest' });
    if (after) query.set('after', after);
    const page = await apiJson(`/v1/jobs?${query}`);
    const statuses = await Promise.all(
      page.jobs.map((j) => apiJson(`/v1/jobs/${encodeURIComponent(j.id)}`).catch((e) => {
        if (e instanceof AuthError) throw e;
        return null;
      })),
    );
    const rows = page.jobs.map((j, k) => {
      const s = statuses[k] || {};
      const result = s.result || null;
      const link = el('a', { href: `/jobs/${encodeURIComponent(j.id)}`, class: 'job-name', text: j.name || j.id });
      return el(
        'tr',
        { 'data-job': j.id },
        cell('Job', el('div', {}, link, el('span', { class: 'job-id mono', text: j.id }))),
        cell('State', stateBadge(s.state || j.state)),
        cell('Progress', el('span', { class: 'progress-cell' }, ...progressCell(s.progress))),
        cell('δ_opt', el('strong', { text: result ? fmtDelta(result.delta_opt) : '—' })),
        cell('Confidence set', result ? confidenceText(result.confidence_set) : '—'),
        cell('Owner', j.owner || s.owner || 'default'),
        cell('Created', fmtTime(j.created_at)),
      );
    });
    $('jobs').tBodies[0].replaceChildren(...rows);
    $('empty').hidden = rows.length > 0;
    const next = $('next');
    next.hidden = !page.next_after;
    if (page.next_after) next.href = `/?${new URLSearchParams({ limit, after: page.next_after })}`;
    $('first').hidden = !after;
    $('content').hidden = false;
    clearMessage();
    const active = page.jobs.some((j, k) => ACTIVE.has((statuses[k] || j).state));
    if (active) poll(loadList, LIST_POLL_MS);
  }

  // ---- one job ---------------------------------------------------------------------

  let shownResult = null;
  window.addEventListener('resize', () => {
    const chart = $('curve') && $('curve').querySelector('svg');
    if (shownResult && chart) {
      chart.replaceWith(curveChart(shownResult.curve || [], shownResult.delta_opt, shownResult.confidence_set));
    }
  });

  const jobId = () => decodeURIComponent(location.pathname.replace(/^\/jobs\//, '').replace(/\/$/, ''));
  let figuresShown = false;

  // The user of the token (GET /v1/whoami), asked once: the owner may change the
  // priority.
  let me = null;

  async function loadJob() {
    const id = jobId();
    const job = await apiJson(`/v1/jobs/${encodeURIComponent(id)}`);
    if (me === null) me = (await apiJson('/v1/whoami')).user;
    renderJob(job);
    $('content').hidden = false;
    clearMessage();
    if (ACTIVE.has(job.state)) {
      poll(loadJob, JOB_POLL_MS);
    } else if (job.state === 'done' && !figuresShown) {
      figuresShown = true;
      await loadFigures(id);
    }
  }

  function renderJob(job) {
    document.title = `drillid · ${job.name || job.id}`;
    $('name').textContent = job.name || job.id;
    $('state').replaceWith(Object.assign(stateBadge(job.state), { id: 'state' }));
    document.body.dataset.state = job.state;
    $('job-id').textContent = job.id;
    $('owner').textContent = job.owner || 'default';
    $('created').textContent = fmtTime(job.created_at);
    $('updated').textContent = fmtTime(job.updated_at);
    const p = job.progress || {};
    const planned = Math.max(p.realizations_planned || 0, 1);
    $('progress').max = planned;
    $('progress').value = Math.min(p.realizations_done || 0, planned);
    $('progress-text').textContent = `${p.realizations_done || 0} of ${p.realizations_planned || 0} realizations${
      job.state === 'analyzing' ? ' · analysing' : ''
    }`;

    const cancel = $('cancel');
    cancel.hidden = !ACTIVE.has(job.state);

    const err = $('job-error');
    if (job.state === 'failed' || job.state === 'cancelled') {
      err.textContent = job.error || (job.state === 'cancelled' ? 'The job was cancelled.' : 'The job failed.');
      err.hidden = false;
    } else {
      err.hidden = true;
    }

    renderQueue(job);
    renderDownloads(job);

    const result = job.result;
    const opt = result ? result.delta_opt : null;
    const rows = (job.deltas || []).map((d) => {
      const notes = [];
      if (d.failed) notes.push(d.error || 'failed');
      if (d.converged) notes.push('converged');
      if (d.stick) notes.push(`${d.stick} stick`);
      if (d.failed_realizations) notes.push(`${d.failed_realizations} unfinished`);
      return el(
        'tr',
        { class: opt !== null && d.delta === opt ? 'opt' : null, 'data-delta': String(d.delta) },
        cell('δ', el('strong', { text: fmtDelta(d.delta) })),
        cell(
          'Realizations',
          el(
            'span',
            { class: 'progress-cell' },
            el('progress', { max: Math.max(d.planned, 1), value: Math.min(d.realizations, Math.max(d.planned, 1)) }),
            el('span', { text: String(d.realizations) }),
          ),
        ),
        cell('Planned', String(d.planned)),
        cell('conv', fmtConv(d.conv)),
        cell('n_s', d.n_s === null || d.n_s === undefined ? '—' : String(d.n_s)),
        cell('L(δ)', fmtL(d.log_likelihood)),
        cell('Notes', notes.join(' · ')),
      );
    });
    for (const r of rows) for (const td of r.cells) td.classList.add('num');
    $('deltas').tBodies[0].replaceChildren(...rows);

    const section = $('result');
    section.hidden = !result;
    if (result) {
      $('delta-opt').textContent = fmtDelta(result.delta_opt);
      $('edge').textContent = result.on_grid_edge ? '(on the edge of the grid)' : '';
      const set = result.confidence_set;
      $('confidence').textContent = set
        ? `${confidenceText(set)}; coverage ${Number(set.coverage).toFixed(2)} over ${set.pseudo_experiments} pseudo-experiments`
        : 'No calibration (analysis.calibration is false): no confidence set.';
      shownResult = result;
      $('curve').replaceChildren(
        curveChart(result.curve || [], opt, set),
        el('p', {
          class: 'legend',
          text: set
            ? `L(δ), log10 of the likelihood, over the grid; shaded: the ${Math.round(set.level * 100)} % confidence set; green: δ_opt.`
            : 'L(δ), log10 of the likelihood, over the grid; green: δ_opt.',
        }),
      );
    }
  }

  const REASONS = {
    no_admitted_worker: 'No admitted worker',
    no_active_worker: 'No active worker',
    owner_share_cap: 'Owner over its share',
    jobs_ahead: 'Jobs ahead',
  };

  function fmtDuration(s) {
    if (!(typeof s === 'number' && Number.isFinite(s))) return null;
    if (s < 90) return `${Math.round(s)} s`;
    if (s < 5400) return `${Math.round(s / 60)} min`;
    if (s < 172800) return `${(s / 3600).toFixed(1)} h`;
    return `${(s / 86400).toFixed(1)} days`;
  }

  // Where a queued or running job stands (docs/api.md, "Fair shares") and why it
  // waits ("Why a job waits"); its owner may change its priority here.
  function renderQueue(job) {
    const active = job.state === 'queued' || job.state === 'running';
    $('queue').hidden = !active;
    if (!active) return;
    const q = job.queue || {};
    $('queue-position').textContent = q.position ? `${q.position}` : '—';
    const eta = fmtDuration(q.eta_seconds);
    $('queue-eta').textContent = eta ? `at most ${eta}` : 'not known yet (no claim in the last minute)';
    $('queue-priority').textContent = job.priority === null || job.priority === undefined ? '—' : String(job.priority);
    $('queue-share').textContent = typeof q.share === 'number' ? `${Math.round(q.share * 100)} %` : 'no claim';
    // What is planned, and the most that may be left when the prefix rule plans more.
    const most = Math.max(q.remaining || 0, q.remaining_at_most || 0);
    $('queue-remaining').textContent = typeof q.remaining !== 'number'
      ? '—'
      : `${q.remaining} realizations${most > q.remaining ? ` (at most ${most})` : ''}`;
    const form = $('priority-form');
    form.hidden = me === null || me !== job.owner;
    const input = $('priority-input');
    if (document.activeElement !== input && typeof job.priority === 'number') input.value = String(job.priority);
    let items;
    if (job.waiting === undefined) {
      items = [el('li', { class: 'clear', text: 'Every open batch is held by a worker.' })];
    } else if (job.waiting.length === 0) {
      items = [el('li', { class: 'clear', text: 'Nothing holds it back: the next claim may take it.' })];
    } else {
      items = job.waiting.map((w) => el(
        'li',
        { 'data-reason': w.reason },
        el('span', { class: 'reason', text: REASONS[w.reason] || w.reason }),
        ': ',
        w.detail || '',
      ));
    }
    $('waiting').replaceChildren(...items);
  }

  function setupPriority() {
    $('priority-form').addEventListener('submit', async (event) => {
      event.preventDefault();
      const input = $('priority-input');
      const priority = Number(input.value);
      const button = $('priority-form').querySelector('button');
      button.disabled = true;
      try {
        const answer = await apiJson(`/v1/jobs/${encodeURIComponent(jobId())}`, {
          method: 'PATCH',
          headers: { 'Content-Type': 'application/json' },
          body: JSON.stringify({ priority }),
        });
        input.blur();
        showMessage(`Priority set to ${answer.priority} (it was ${answer.previous_priority}).`, false, true);
        await loadJob();
      } catch (e) {
        if (e instanceof ApiError) showMessage(e.message, true, true);
        else handle(e);
      } finally {
        button.disabled = false;
      }
    });
  }

  // The result as JSON and as a table, and the realizations as NumPy arrays, once done.
  function renderDownloads(job) {
    const done = job.state === 'done';
    $('downloads').hidden = !done;
    if (!done) return;
    const base = `/v1/jobs/${encodeURIComponent(job.id)}`;
    const links = [
      ['dl-json', `${base}/result`, 'result.json'],
      ['dl-csv', `${base}/result.csv`, 'result.csv'],
      ['dl-npz', `${base}/spectra.npz`, `${job.id}-spectra.npz`],
    ];
    for (const [id, href, name] of links) {
      $(id).href = href;
      $(id).setAttribute('download', name);
    }
    $('dl-npz-item').hidden = job.realizations === 'purged';
  }

  // A link of the API cannot carry the bearer token: with one, the file is fetched
  // with it and saved from a blob: URL.
  function setupDownloads() {
    for (const id of ['dl-json', 'dl-csv', 'dl-npz']) {
      $(id).addEventListener('click', async (event) => {
        if (!token()) return;
        event.preventDefault();
        const link = event.currentTarget;
        try {
          const r = await api(link.getAttribute('href'));
          if (!r.ok) {
            const body = await r.json().catch(() => null);
            throw new ApiError(r.status, (body && body.error) || `${r.status} ${r.statusText}`);
          }
          const url = URL.createObjectURL(await r.blob());
          const a = el('a', { href: url, download: link.getAttribute('download') });
          document.body.append(a);
          a.click();
          a.remove();
          setTimeout(() => URL.revokeObjectURL(url), 60000);
        } catch (e) {
          if (e instanceof ApiError) showMessage(e.message, true, true);
          else handle(e);
        }
      });
    }
  }

  // The curve L(δ) as an SVG: the confidence set shaded, δ_opt marked, and points far
  // below the rest drawn at the bottom edge as marked triangles (their value in the
  // table), so that one very unlikely δ does not flatten the curve.
  function curveChart(curve, opt, set) {
    // Drawn at the width it is shown at, so its text keeps its size on a phone.
    const room = $('curve').clientWidth - 20;
    const W = Math.round(Math.min(720, Math.max(300, room > 0 ? room : 720)));
    const H = W < 500 ? 240 : 300, left = 64, right = 16, top = 18, bottom = 46;
    const pts = curve.filter((c) => Number.isFinite(c.delta));
    const chart = svg('svg', { viewBox: `0 0 ${W} ${H}`, role: 'img' });
    chart.append(svg('title', {}, 'L(δ) over the grid'));
    const finite = pts.map((c) => c.log_likelihood).filter(Number.isFinite).sort((a, b) => a - b);
    if (pts.length === 0 || finite.length === 0) {
      chart.append(svg('text', { x: W / 2, y: H / 2, 'text-anchor': 'middle' }, 'no finite L(δ)'));
      return chart;
    }
    const yMax = finite[finite.length - 1];
    let yMin = finite[0];
    if (finite.length >= 3) {
      // Tukey's lower fence over the values, at least the span of the best half.
      const q = (f) => finite[Math.min(finite.length - 1, Math.floor(f * (finite.length - 1)))];
      const q1 = q(0.25), q3 = q(0.75), iqr = Math.max(q3 - q1, (yMax - q(0.5)) || 0, 1e-9);
      yMin = Math.max(yMin, q1 - 3 * iqr);
    }
    let pad = (yMax - yMin) * 0.08;
    if (!(pad > 0)) pad = Math.max(Math.abs(yMax) * 0.05, 1);
    const y0 = yMin - pad, y1 = yMax + pad;
    const xs = pts.map((c) => c.delta);
    let x0 = Math.min(...xs), x1 = Math.max(...xs);
    const step = xs.length > 1 ? (x1 - x0) / (xs.length - 1) : 0.01;
    x0 -= step / 2;
    x1 += step / 2;
    const X = (d) => left + ((d - x0) / (x1 - x0)) * (W - left - right);
    const Y = (v) => top + ((y1 - Math.max(v, y0)) / (y1 - y0)) * (H - top - bottom);

    if (set && set.deltas) {
      // One band per run of neighbouring grid values of the set.
      const members = new Set(set.deltas);
      let start = null;
      xs.forEach((d, k) => {
        if (members.has(d) && start === null) start = k;
        if (start !== null && (!members.has(d) || k === xs.length - 1)) {
          const end = members.has(d) ? k : k - 1;
          const a = start === 0 ? x0 : (xs[start - 1] + xs[start]) / 2;
          const b = end === xs.length - 1 ? x1 : (xs[end] + xs[end + 1]) / 2;
          chart.append(svg('rect', { class: 'band', x: X(a), y: top, width: X(b) - X(a), height: H - top - bottom }));
          start = null;
        }
      });
    }
    for (const v of niceTicks(y0, y1, 5)) {
      chart.append(svg('line', { class: 'grid', x1: left, x2: W - right, y1: Y(v), y2: Y(v) }));
      chart.append(svg('text', { x: left - 8, y: Y(v) + 4, 'text-anchor': 'end' }, shortNumber(v)));
    }
    const every = Math.max(1, Math.ceil(xs.length / 10));
    xs.forEach((d, k) => {
      if (k % every === 0) chart.append(svg('text', { x: X(d), y: H - bottom + 18, 'text-anchor': 'middle' }, fmtDelta(d)));
    });
    chart.append(svg('line', { class: 'axis', x1: left, x2: W - right, y1: H - bottom, y2: H - bottom }));
    chart.append(svg('line', { class: 'axis', x1: left, x2: left, y1: top, y2: H - bottom }));
    chart.append(svg('text', { x: (left + W - right) / 2, y: H - 8, 'text-anchor': 'middle' }, 'δ'));
    chart.append(svg('text', { x: 16, y: (top + H - bottom) / 2, 'text-anchor': 'middle', transform: `rotate(-90 16 ${(top + H - bottom) / 2})` }, 'L(δ)'));

    // The line, broken at non-finite values.
    let run = [];
    const flush = () => {
      if (run.length > 1) chart.append(svg('polyline', { class: 'line', points: run.join(' ') }));
      run = [];
    };
    for (const c of pts) {
      if (Number.isFinite(c.log_likelihood)) run.push(`${X(c.delta).toFixed(1)},${Y(c.log_likelihood).toFixed(1)}`);
      else flush();
    }
    flush();
    let clipped = 0;
    for (const c of pts) {
      if (!Number.isFinite(c.log_likelihood)) continue;
      const x = X(c.delta);
      if (c.log_likelihood < y0) {
        clipped += 1;
        const y = H - bottom - 2;
        const tri = svg('polygon', { class: 'clipped', points: `${x - 5},${y - 8} ${x + 5},${y - 8} ${x},${y}` });
        tri.append(svg('title', {}, `δ = ${fmtDelta(c.delta)}: L = ${fmtL(c.log_likelihood)} (below the view)`));
        chart.append(tri);
        continue;
      }
      const isOpt = opt !== null && c.delta === opt;
      const dot = svg('circle', { class: isOpt ? 'opt' : 'point', cx: x, cy: Y(c.log_likelihood), r: isOpt ? 6 : 3.5 });
      dot.append(svg('title', {}, `δ = ${fmtDelta(c.delta)}: L = ${fmtL(c.log_likelihood)}`));
      chart.append(dot);
      if (isOpt) {
        const anchor = x > W - 140 ? 'end' : 'start';
        const y = Y(c.log_likelihood);
        // Above the point, or below it when the point is near the top.
        const ly = y - top < 30 ? y + 22 : y - 12;
        chart.append(svg('text', { class: 'label', x: x + (anchor === 'end' ? -10 : 10), y: ly, 'text-anchor': anchor }, `δ_opt = ${fmtDelta(c.delta)}`));
      }
    }
    if (clipped > 0) {
      chart.append(svg('text', { x: W - right, y: top + 12, 'text-anchor': 'end' }, `▼ ${clipped} below the view (values in the table)`));
    }
    return chart;
  }

  function niceTicks(lo, hi, n) {
    const span = hi - lo;
    if (!(span > 0)) return [lo];
    const raw = span / n;
    const mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
    const ticks = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) ticks.push(Number(v.toPrecision(12)));
    return ticks;
  }

  function shortNumber(v) {
    const a = Math.abs(v);
    if (a >= 1e5 || (a > 0 && a < 1e-3)) return v.toExponential(1);
    return String(Number(v.toPrecision(6)));
  }

  // Every figure of a done job. An <img src> cannot carry the bearer token, so each SVG
  // is fetched with it and shown from a blob: URL.
  async function loadFigures(id) {
    const section = $('figures-section');
    const box = $('figures');
    const note = $('figures-note');
    section.hidden = false;
    let list;
    try {
      list = await apiJson(`/v1/jobs/${encodeURIComponent(id)}/figures`);
    } catch (e) {
      if (e instanceof AuthError) throw e;
      note.textContent = `The figures are not available: ${e.message}`;
      note.hidden = false;
      return;
    }
    const figures = (list && list.figures) || [];
    note.hidden = figures.length > 0;
    if (figures.length === 0) note.textContent = 'This job has no figures.';
    const items = figures.map((f) => {
      const img = el('img', { alt: f.title || f.name, 'data-figure': f.name });
      const link = el('a', { download: `${f.name}.svg`, title: 'Save the SVG' }, img);
      return { f, img, link, node: el('figure', {}, link, el('figcaption', { text: f.title || f.name })) };
    });
    box.replaceChildren(...items.map((i) => i.node));
    await Promise.all(
      items.map(async ({ f, img, link, node }) => {
        try {
          const r = await api(`/v1/jobs/${encodeURIComponent(id)}/figures/${encodeURIComponent(f.name)}.svg`);
          if (!r.ok) throw new Error(`${r.status} ${r.statusText}`);
          const blob = await r.blob();
          const url = URL.createObjectURL(blob.type === 'image/svg+xml' ? blob : new Blob([blob], { type: 'image/svg+xml' }));
          img.addEventListener('load', () => img.setAttribute('data-loaded', 'true'), { once: true });
          img.src = url;
          link.href = url;
        } catch (e) {
          if (e instanceof AuthError) throw e;
          node.append(el('p', { class: 'message error', text: `${f.name}: ${e.message}` }));
        }
      }),
    );
  }

  function setupCancel() {
    const button = $('cancel');
    let armed = null;
    button.addEventListener('click', async () => {
      if (!armed) {
        button.textContent = 'Click again to cancel';
        button.classList.add('armed');
        armed = setTimeout(() => {
          armed = null;
          button.textContent = 'Cancel job';
          button.classList.remove('armed');
        }, 5000);
        return;
      }
      clearTimeout(armed);
      armed = null;
      button.disabled = true;
      showMessage('', false);
      try {
        const r = await api(`/v1/jobs/${encodeURIComponent(jobId())}`, { method: 'DELETE' });
        if (!r.ok) {
          const body = await r.json().catch(() => null);
          showMessage((body && body.error) || `${r.status} ${r.statusText}`, true, true);
        }
        await loadJob();
      } catch (e) {
        // Another user's job (403 naming its owner): the answer stays on the page.
        if (e instanceof ApiError) showMessage(e.message, true, true);
        else handle(e);
      } finally {
        button.disabled = false;
        button.textContent = 'Cancel job';
        button.classList.remove('armed');
      }
    });
  }

  document.addEventListener('DOMContentLoaded', () => {
    const page = document.body.dataset.page;
    if (page === 'list') guarded(loadList);
    else if (page === 'job') {
      setupCancel();
      setupPriority();
      setupDownloads();
      guarded(loadJob);
    }
  });
})();
