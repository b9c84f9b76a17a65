"""Exposure: TLS required off loopback (or an explicit --insecure-http), trusted Host names, HTTPS with
uvicorn's own TLS and a ``__Host-`` Secure cookie (certificates from trustme, a real TLS handshake)."""
from __future__ import annotations

import httpx
import pytest
from pydantic import ValidationError

from server.settings import Settings, is_loopback


@pytest.mark.parametrize("host,loop", [("127.0.0.1", True), ("127.0.0.2", True), ("::1", True), ("[::1]", True),
                                       ("localhost", True), ("0.0.0.0", False), ("::", False), ("10.1.2.3", False),
                                       ("console.lab", False)])
def test_loopback(host, loop):
    assert is_loopback(host) is loop


def test_non_loopback_needs_tls_or_an_explicit_insecure_http(tmp_path):
    with pytest.raises(ValidationError, match="give --certfile and --keyfile"):
        Settings(host="0.0.0.0")
    s = Settings(host="0.0.0.0", insecure_http=True, allowed_hosts="console.lab, 10.0.0.5")  # as env var text
    assert s.trusted_hosts() == ("127.0.0.1", "localhost", "::1", "console.lab", "10.0.0.5")  # no wildcard
    assert Settings(host="10.1.2.3", insecure_http=True).trusted_hosts()[-1] == "10.1.2.3"
    (tmp_path / "c.pem").write_text("x")
    with pytest.raises(ValidationError, match="needs both --certfile and --keyfile"):
        Settings(host="10.1.2.3", certfile=tmp_path / "c.pem")
    with pytest.raises(ValidationError, match="file not found"):
        Settings(certfile=tmp_path / "missing.pem", keyfile=tmp_path / "c.pem")
    with pytest.raises(ValidationError, match="not a host name"):
        Settings(allowed_hosts=["http://x/"])


def test_serve_refuses_a_network_host_without_tls_in_one_line():
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "cli.main", "serve", "--host", "0.0.0.0", "--http-port", "0"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert "reachable from the network" in p.stderr and "--insecure-http" in p.stderr


def test_https_with_uvicorns_tls_and_a_secure_host_cookie(tmp_path):
    trustme = pytest.importorskip("trustme")
    from tests.server.conftest import LiveServer, make_settings

    ca = trustme.CA()
    cert = ca.issue_cert("127.0.0.1", "localhost")
    certfile, keyfile, cafile = tmp_path / "cert.pem", tmp_path / "key.pem", tmp_path / "ca.pem"
    cert.private_key_and_cert_chain_pem.write_to_path(str(certfile))
    cert.private_key_pem.write_to_path(str(keyfile))
    ca.cert_pem.write_to_path(str(cafile))
    srv = LiveServer(make_settings(tmp_path, certfile=certfile, keyfile=keyfile)).start()
    try:
        base = f"https://127.0.0.1:{srv.port}"
        import ssl

        ctx = ssl.create_default_context(cafile=str(cafile))
        with httpx.Client(base_url=base, verify=ctx, timeout=10) as c:
            assert c.get("/api/status").status_code == 401
            assert c.get("/api/status", headers={"Authorization": f"Bearer {srv.token}"}).status_code == 200
            code = srv.auth.create_login_code("tls-user", "viewer")
            # the origin of an HTTPS console is https://...; the http:// one is another origin
            assert c.post("/api/auth/login", json={"code": code}, headers={"Origin": f"http://127.0.0.1:{srv.port}"}
                          ).status_code == 403
            r = c.post("/api/auth/login", json={"code": code}, headers={"Origin": base})
            assert r.status_code == 200, r.text
            cookie = r.headers["set-cookie"]
            assert cookie.startswith(f"__Host-oitrack_session_{srv.port}=") and "Secure" in cookie
            assert "HttpOnly" in cookie and "SameSite=strict" in cookie and "Path=/" in cookie
        with pytest.raises(httpx.HTTPError):  # plain HTTP is not served on the TLS port
            httpx.get(f"http://127.0.0.1:{srv.port}/api/status", timeout=5).raise_for_status()
    finally:
        srv.stop()
