// The limnerd REST API (api/openapi.yaml), as the viewer uses it.
const API = '/api/v1';
// Session ids are hex, but the URL carries whatever the user typed.
const S = (sid) => encodeURIComponent(sid);

async function json(path) {
  return parse(await fetch(API + path));
}

async function parse(res) {
  const body = await res.json().catch(() => null);
  if (!res.ok) {
    const message = body && body.error ? body.error.message : res.statusText;
    const error = new Error(message);
    error.status = res.status;
    error.code = body && body.error ? body.error.code : '';
    throw error;
  }
  return body;
}

export const listSessions = () => json('/sessions').then((b) => b.sessions);
export const getSession = (sid) => json(`/sessions/${S(sid)}`);
export const getJobs = (sid) => json(`/sessions/${S(sid)}/jobs`).then((b) => b.jobs);
export const getImages = (sid) => json(`/sessions/${S(sid)}/images`).then((b) => b.images);
// A hierarchy chunk's bytes. `revalidate` (polling while colors change)
// asks the server with the cached copy's ETag: a 304 costs a few bytes.
export async function getChunk(sid, key, { revalidate = false } = {}) {
  // The page's inline script started the root chunk's request before the
  // bundle ran (index.html); it is used once, later polls fetch afresh.
  const pre = window.limnerPrefetch;
  let res;
  if (key === '0-0-0-0' && !revalidate && pre && pre.sid === sid && pre.root) {
    res = await pre.root.catch(() => null);
    pre.root = null;
  }
  if (!res) res = await fetch(chunkUrl(sid, key), revalidate ? { cache: 'no-cache' } : {});
  if (!res.ok) await parse(res); // throws with the server's message
  return res.arrayBuffer();
}

export function chunkUrl(sid, key) {
  return `${API}/sessions/${S(sid)}/tiles/hierarchy/${key}.bin`;
}
export const getProvenance = (sid, index) => json(`/sessions/${S(sid)}/points/${index}/provenance`);

export function nodeUrl(sid, key, mode, version) {
  return `${API}/sessions/${S(sid)}/tiles/nodes/${key}.bin?mode=${mode}&v=${version}`;
}

export function cropUrl(sid, image, u, v) {
  const q = `u=${u.toFixed(2)}&v=${v.toFixed(2)}&size=48&zoom=5`;
  return `${API}/sessions/${S(sid)}/images/${encodeURIComponent(image)}/crop?${q}`;
}
