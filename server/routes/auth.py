"""Sign-in, sign-out, who am I; tokens, login links and the audit log (admin).

::

    GET  /login                         the sign-in screen (public): takes the one-time code from
                                        the link's #fragment (never sent in a URL, so never logged)
                                        or a pasted token
    POST /api/auth/login {code|token}   -> session cookie (HttpOnly, SameSite=Strict)     public
    POST /api/auth/logout               ends this browser's session, clears the cookie    viewer
    GET  /api/auth/me                   name, role, how signed in, what the role may do   viewer
    GET  /api/auth/tokens               API tokens (never their secrets)                  admin
    POST /api/auth/tokens {name, role?, expires_days?, label?}  -> the token, once        admin
    POST /api/auth/tokens/{id}/revoke                                                     admin
    POST /api/auth/login-links {name, role?}  -> a one-time sign-in link for a person     admin
    GET  /api/auth/principals                                                             admin
    GET  /api/audit?limit=&before_id=&actor=&action=   audit rows, newest first           admin
"""
from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query, Request, Response
from fastapi.responses import FileResponse
from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.auth import LOGIN_CODE_S, AuthDep, AuthError, Principal, Public, RequireAdmin, RequireViewer
from server.deps import errors
from server.errors import ControlError
from server.routes.pages import WEB_DIR
from storage.errors import NotFoundError, StoreError

router = APIRouter(tags=["auth"])

RoleName = Literal["viewer", "operator", "calibrator", "admin"]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


class LoginRequest(_Request):
    code: str | None = Field(None, max_length=200, description="the one-time code of a login link")
    token: str | None = Field(None, max_length=200, description="an API token (oitrack token create)")

    @model_validator(mode="after")
    def _one(self) -> "LoginRequest":
        if (self.code is None) == (self.token is None):
            raise ValueError("give either code (from a login link) or token")
        return self


class MePublic(BaseModel):
    name: str
    role: RoleName
    via: Literal["token", "session", "no-auth"]
    expires_utc: str | None
    roles: dict[str, bool] = Field(description="for each role: whether this principal has it")
    auth: bool = Field(description="false while the console runs with --no-auth")
    persistent: bool = Field(description="false: no --db, tokens and the audit log last only for this run")


class TokenCreate(_Request):
    name: str = Field(min_length=1, max_length=100, description="principal (created with `role` if new)")
    role: RoleName | None = Field(None, description="role of a new principal (an existing one keeps its own)")
    expires_days: float | None = Field(None, gt=0, le=3650, description="lifetime; none: until revoked")
    label: str = Field("", max_length=100, description="what the token is for")


class TokenPublic(BaseModel):
    id: int
    principal: str
    role: str
    kind: str
    label: str
    created_utc: str
    created_by: str
    expires_utc: str | None
    revoked_utc: str | None
    last_used_utc: str | None
    valid: bool


class TokenCreatedPublic(BaseModel):
    token: str = Field(description="the secret: shown this once, stored only as its HMAC")
    info: TokenPublic


class LoginLinkCreate(_Request):
    name: str = Field(min_length=1, max_length=100)
    role: RoleName | None = None


class LoginLinkPublic(BaseModel):
    url: str = Field(description="one-time sign-in link, valid 15 minutes (the code is in the #fragment)")
    expires_s: float


def _token_public(t) -> TokenPublic:
    d = t.to_dict()
    return TokenPublic(valid=t.valid, **{k: d[k] for k in TokenPublic.model_fields if k != "valid"})


def _client(request: Request) -> str:
    c = request.client
    return f"{c.host}:{c.port}" if c else "-"


@router.get("/login", include_in_schema=False)
def login_page(_: Public) -> FileResponse:
    return FileResponse(WEB_DIR / "login.html", media_type="text/html",
                        headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer"})


@router.post("/api/auth/login", response_model=MePublic, summary="Sign in (browser session)",
             responses={401: {"description": "the code or token is not valid"}},
             description="Exchanges a one-time login code (the link `oitrack serve` prints, or `POST "
                         "/api/auth/login-links`) or an API token for a session cookie (HttpOnly, "
                         "SameSite=Strict, `session_hours`). A code works once.")
def login(body: LoginRequest, request: Request, response: Response, auth: AuthDep, _: Public) -> MePublic:
    if not auth.enabled:
        raise ControlError(409, "authentication is off (--no-auth): there is nothing to sign in to")
    if body.code is not None:
        cred = auth.store.consume_login(body.code)
        what = "the login link is unknown, used already or expired: ask for a new one (oitrack serve prints one)"
    else:
        cred = auth.store.verify(body.token, ("api",))
        what = "the token is unknown, revoked or expired"
    if cred is None:
        raise AuthError(401, what)
    secret, life = auth.start_session(cred, _client(request))
    auth.set_cookie(response, secret, life)

    who = Principal(cred.name, cred.role, "session", cred.principal_id, None, None)
    request.state.principal = who
    request.state.audit_target = f"session of {cred.name} ({'login link' if body.code else 'token'} {cred.token_id})"
    return MePublic(**who.public(), auth=True, persistent=auth.persistent)


@router.post("/api/auth/logout", summary="Sign out", description="Ends this browser's session (the cookie is "
             "cleared and the session revoked; its websockets close). With a bearer token nothing changes.")
def logout(response: Response, auth: AuthDep, who: RequireViewer) -> dict:
    ended = auth.end_session(who)
    auth.clear_cookie(response)
    return {"signed_out": ended, "name": who.name}


@router.get("/api/auth/me", response_model=MePublic, summary="Who is signed in")
def me(auth: AuthDep, who: RequireViewer) -> MePublic:
    return MePublic(**who.public(), auth=auth.enabled, persistent=auth.persistent)


@router.get("/api/auth/tokens", response_model=list[TokenPublic], summary="List API tokens")
def list_tokens(auth: AuthDep, _: RequireAdmin,
                all: Annotated[bool, Query(description="include revoked and expired ones")] = False) -> list:
    return [_token_public(t) for t in auth.store.list_tokens(include_invalid=all)]


@router.post("/api/auth/tokens", response_model=TokenCreatedPublic, status_code=201, summary="Create an API token",
             responses=errors(409))
def create_token(body: TokenCreate, request: Request, auth: AuthDep, who: RequireAdmin) -> TokenCreatedPublic:
    try:
        secret, info = auth.store.create_token(
            body.name, body.role, kind="api", label=body.label, by=who.name,
            expires_s=body.expires_days * 86400.0 if body.expires_days else None)
    except StoreError as e:
        raise ControlError(409, str(e)) from None
    request.state.audit_target = f"token {info.id} of {info.principal}"
    return TokenCreatedPublic(token=secret, info=_token_public(info))


@router.post("/api/auth/tokens/{token_id}/revoke", response_model=TokenPublic, summary="Revoke a token",
             responses=errors(404))
def revoke_token(token_id: Annotated[int, Path(ge=1)], auth: AuthDep, who: RequireAdmin) -> TokenPublic:
    try:
        return _token_public(auth.revoke(token_id, who.name))
    except NotFoundError as e:
        raise ControlError(404, str(e)) from None


@router.post("/api/auth/login-links", response_model=LoginLinkPublic, status_code=201,
             summary="A one-time sign-in link for a person", responses=errors(409))
def create_login_link(body: LoginLinkCreate, request: Request, auth: AuthDep, who: RequireAdmin) -> LoginLinkPublic:
    try:
        code = auth.create_login_code(body.name, body.role, by=who.name)
    except StoreError as e:
        raise ControlError(409, str(e)) from None
    request.state.audit_target = f"login link for {body.name}"
    return LoginLinkPublic(url=f"{request.base_url}login#code={code}", expires_s=LOGIN_CODE_S)


@router.get("/api/auth/principals", summary="List principals")
def list_principals(auth: AuthDep, _: RequireAdmin) -> list[dict]:
    return [p.to_dict() for p in auth.store.list_principals()]


@router.get("/api/audit", summary="Audit log (newest first)", tags=["audit"],
            description="Every state-changing request (principal, role, client, action, target, outcome) "
                        "and every change of calibrations and tokens, newest first; page back with "
                        "`before_id` = the smallest id received.")
def audit(auth: AuthDep, _: RequireAdmin,
          limit: Annotated[int, Query(ge=1, le=5000)] = 100,
          before_id: Annotated[int | None, Query(ge=1)] = None,
          actor: Annotated[str | None, Query(max_length=200)] = None,
          action: Annotated[str | None, Query(max_length=40)] = None) -> dict:
    rows = auth.store.audit(limit=limit, before_id=before_id, actor=actor, action=action)
    return {"items": [r.to_dict() for r in rows], "persistent": auth.persistent}
