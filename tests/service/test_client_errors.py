"""What the CLI's client says when a request fails: the field as the user wrote it, and what to do."""

from __future__ import annotations

import socket

import pytest

from service.client import ApiError, Client


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_api_says_how_to_start_it():
    client = Client(f"http://127.0.0.1:{free_port()}", timeout=2.0)  # nothing listens there
    with pytest.raises(ApiError) as error:
        client.request("GET", "/sweeps")
    message = str(error.value)
    assert error.value.status == 0 and "HTTP 0" not in message
    assert message.startswith("cannot reach the API at http://127.0.0.1:")
    assert "hjepa serve" in message and "HJEPA_API_URL" in message


def test_validation_errors_name_the_field_without_the_transport_prefix():
    detail = [
        {"loc": ["body", "base", "task"], "msg": "Input should be 'reach' or 'push'"},
        {"loc": ["query", "owner"], "msg": "NUL is not allowed"},
        {"loc": ["body"], "msg": "Field required"},
    ]
    message = str(ApiError(422, detail))
    assert message == (
        "HTTP 422: base.task: Input should be 'reach' or 'push'; owner: NUL is not allowed; body: Field required"
    )


def test_a_missing_token_says_how_to_get_one(client):
    with pytest.raises(ApiError) as error:
        Client("http://test", None, http=client).request("GET", "/sweeps")
    assert error.value.status == 401
    assert "HJEPA_TOKEN" in str(error.value) and "hjepa token create" in str(error.value)
