// The login form: POST the token to /api/login (which sets an HttpOnly cookie holding a login
// id, never the token), then go on to `next` — a view of this server only, as the server checks
// too.

const form = document.getElementById('login');
const error = document.getElementById('login-error');

// The views a login may go back to. A prefix check is not enough: browsers drop tabs and
// newlines from a URL, so `/\t/evil.example/` would become `//evil.example/`, another site.
const VIEWS = ['/', '/supervisor/', '/review/'];

function nextPath() {
  const next = new URLSearchParams(location.search).get('next') || '/';
  const [path, ...rest] = next.split('?');
  const query = rest.join('?');
  const plain = /^[A-Za-z0-9\-_.~=&%+]*$/.test(query);
  return VIEWS.includes(path) && plain ? next : '/';
}

form.addEventListener('submit', async (e) => {
  e.preventDefault();
  error.hidden = true;
  const token = form.elements.token.value.trim();
  let r;
  try {
    r = await fetch('/api/login', {
      method: 'POST',
      headers: { 'Content-Type': 'application/json' },
      body: JSON.stringify({ token }),
    });
  } catch (err) {
    error.textContent = `the server cannot be reached: ${err.message}`;
    error.hidden = false;
    return;
  }
  if (r.ok) {
    location.replace(nextPath());
    return;
  }
  const body = await r.json().catch(() => ({}));
  error.textContent = body.error || `refused (${r.status})`;
  error.hidden = false;
  form.elements.token.select();
});
