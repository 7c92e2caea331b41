// The login form: POST the token to /api/login (which sets an HttpOnly cookie), then go on to
// `next` — a path of this server only, as the server checks too.

const form = document.getElementById('login');
const error = document.getElementById('login-error');

function nextPath() {
  const next = new URLSearchParams(location.search).get('next') || '/';
  return next.startsWith('/') && !next.startsWith('//') && !next.includes('\\') ? next : '/';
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
