// Who is signed in (GET /api/auth/me), shown in the header with a sign-out button; elements that
// need a role the principal lacks (data-needs="operator" etc.) are hidden. The API refuses those
// actions anyway: hiding is for clarity, not for security. With --no-auth a red banner says so.
export async function session() {
  let me = null;
  try {
    const r = await fetch("/api/auth/me");
    if (r.status === 401) { location.href = `/login?next=${encodeURIComponent(location.pathname + location.hash)}`; return null; }
    if (r.ok) me = await r.json();
  } catch (e) { return null; }
  if (!me) return null;
  applyRoles(me);
  const header = document.querySelector("header");
  const who = document.createElement("span");
  who.id = "who";
  who.textContent = `${me.name} (${me.role})`;
  if (me.via === "session") {
    const b = document.createElement("button");
    b.id = "btn-signout";
    b.textContent = "Sign out";
    b.onclick = async () => {
      await fetch("/api/auth/logout", { method: "POST" });
      location.href = "/login";
    };
    who.append(b);
  }
  header.append(who);
  if (!me.auth) {
    const ban = document.createElement("div");
    ban.className = "auth-banner";
    ban.id = "no-auth-banner";
    ban.textContent = "Authentication is OFF (--no-auth): anyone who can reach this console controls the tracker.";
    header.after(ban);
  }
  return me;
}

export function applyRoles(me, root = document) {
  document.body.dataset.role = me.role;
  for (const el of root.querySelectorAll("[data-needs]")) el.classList.toggle("role-hidden", !me.roles[el.dataset.needs]);
}

export function can(me, role) { return !!(me && me.roles && me.roles[role]); }
