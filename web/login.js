// The sign-in screen. The one-time code of a login link arrives in the URL fragment (#code=...),
// which the browser never sends to a server (so it is in no access log and no Referer); it is
// exchanged for an HttpOnly, SameSite=Strict session cookie by POST /api/auth/login, then removed
// from the address bar. A pasted API token is exchanged the same way.
const $ = (id) => document.getElementById(id);

function next() {
  const n = new URLSearchParams(location.search).get("next") || "/";
  return n.startsWith("/") && !n.startsWith("//") ? n : "/"; // only paths of this console
}

async function signIn(body) {
  $("login-error").textContent = "";
  $("login-state").textContent = "signing in ...";
  try {
    const r = await fetch("/api/auth/login", { method: "POST", headers: { "content-type": "application/json" },
      body: JSON.stringify(body) });
    const j = await r.json().catch(() => ({}));
    if (!r.ok) {
      const d = j.detail;
      throw new Error(Array.isArray(d) ? d.map((e) => e.msg).join("; ") : d || `${r.status}`);
    }
    $("login-state").textContent = `signed in as ${j.name} (${j.role})`;
    location.replace(next());
  } catch (e) {
    $("login-state").textContent = "not signed in";
    $("login-error").textContent = String(e.message || e);
  }
}

const m = location.hash.match(/code=([A-Za-z0-9_\-]+)/);
if (m) {
  history.replaceState(null, "", location.pathname + location.search); // the code leaves the address bar
  signIn({ code: m[1] });
}
$("form-token").onsubmit = (ev) => {
  ev.preventDefault();
  const t = $("in-token").value.trim();
  if (t) signIn({ token: t });
};
