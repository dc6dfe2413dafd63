"""The HTTP transport: POST /complete (multipart), GET /v1/model, /healthz and /readyz (httpx)."""

from __future__ import annotations

import ssl
from pathlib import Path
from typing import Any

import httpx

from fishdreamer_client.base import DEFAULT_TIMEOUT_S, AsyncClientBase, RetryHook
from fishdreamer_client.errors import UNREACHABLE, DeadlineExceededError, UnavailableError, error_from_http
from fishdreamer_client.options import CompleteOptions
from fishdreamer_client.results import Completion, Health, ModelInfo
from fishdreamer_client.retry import Retry


class AsyncHttpClient(AsyncClientBase):
    """``AsyncHttpClient("http://127.0.0.1:8000")``; ``https://`` with ``tls_ca=`` to trust a private CA."""

    def __init__(
        self,
        url: str,
        *,
        api_key: str | None = None,
        tls_ca: str | Path | None = None,
        timeout: float = DEFAULT_TIMEOUT_S,
        retry: Retry = Retry(),
        on_retry: RetryHook | None = None,
        max_connections: int = 16,
    ) -> None:
        super().__init__(api_key=api_key, timeout=timeout, retry=retry, on_retry=on_retry)
        base = url.rstrip("/")
        self.url = base.removesuffix("/complete")
        verify: Any = ssl.create_default_context(cafile=str(tls_ca)) if tls_ca is not None else True
        self._http = httpx.AsyncClient(
            base_url=self.url,
            verify=verify,
            headers={"x-api-key": api_key} if api_key else {},
            limits=httpx.Limits(max_connections=max_connections),
        )

    async def _complete_once(self, image: bytes, options: CompleteOptions, timeout: float) -> Completion:
        response = await self._send(
            "POST", "/complete", timeout, files={"image": ("image", image)}, params=options.http_params()
        )
        return Completion.from_json(response.json())

    async def _model_info_once(self, timeout: float) -> ModelInfo:
        return ModelInfo.from_json((await self._send("GET", "/v1/model", timeout)).json())

    async def _health(self, timeout: float) -> Health:
        try:
            live = await self._http.get("/healthz", timeout=timeout)
            ready = await self._http.get("/readyz", timeout=timeout)
        except httpx.HTTPError:
            return Health(live=False, ready=False)
        state = live.json().get("state", "") if live.status_code == 200 else ""
        return Health(live=live.status_code == 200, ready=ready.status_code == 200, state=state)

    async def _send(self, method: str, path: str, timeout: float, **kw: Any) -> httpx.Response:
        try:
            response = await self._http.request(method, path, timeout=timeout, **kw)
        except httpx.TimeoutException as exc:
            raise DeadlineExceededError("deadline_exceeded", f"{self.url}{path}: no answer in time ({exc})") from None
        except httpx.HTTPError as exc:  # refused, DNS, TLS: nothing reached the service
            raise UnavailableError(UNREACHABLE, f"cannot reach {self.url}{path}: {exc}") from None
        if response.status_code >= 400:
            try:
                body: Any = response.json()
            except ValueError:
                body = response.text
            raise error_from_http(response.status_code, response.headers, body)
        return response

    async def close(self) -> None:
        await self._http.aclose()
