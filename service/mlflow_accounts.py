"""Members' MLflow accounts, made from the service's members.

In both topologies MLflow runs its basic-auth app: the service's account (`HJEPA_MLFLOW_TRACKING_USERNAME`,
the app's admin) is the only one that writes the sweeps, and every other account reads them
(`default_permission = READ`, scripts/topology.sh auth-ini). `member_account(settings, name)` gives a
member of the service an account of the same name with a fresh generated password: it creates the
account, or resets the password of an existing one (the old password stops working). It never makes an
MLflow admin, and it refuses the service's own account name, whose password the service and the Ray
workers log with. Which names are members is the caller's check (`hjepa token mlflow NAME` asks the
API); this module talks to MLflow only.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager

from service.settings import MLFLOW_CREDENTIAL_ENV, Settings

PASSWORD_BYTES = 18  # 24 URL-safe characters; the app asks for at least 8
# An admin at a terminal wants an answer in seconds: MLflow's client would otherwise retry an
# unreachable server 7 times with backoff (minutes) before saying anything.
FAIL_FAST_HTTP = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0", "MLFLOW_HTTP_REQUEST_TIMEOUT": "10"}


class AccountError(Exception):
    """The account could not be made; the message says what to change."""


def member_account(settings: Settings, name: str) -> tuple[str, bool]:
    """Create `name`'s read-only account (or reset its password); return (password, created)."""
    from mlflow.exceptions import MlflowException
    from mlflow.server import get_app_client

    uri = settings.mlflow_tracking_uri
    if not uri.startswith(("http://", "https://")):
        raise AccountError(f"MLflow accounts live on an MLflow server; HJEPA_MLFLOW_TRACKING_URI is {uri!r} "
                           "(the embedded store has no accounts: nothing but this machine reaches it)")
    service_account, service_password = service_credentials(settings)
    if not service_account or not service_password:
        raise AccountError("the MLflow basic-auth app's admin account is not set: set HJEPA_MLFLOW_TRACKING_USERNAME "
                           "and HJEPA_MLFLOW_TRACKING_PASSWORD (or MLflow's MLFLOW_TRACKING_*, as compose.yaml does)")
    if name == service_account:
        raise AccountError(f"name: {name!r} is the service's own MLflow account; its password is the deployment's "
                           "(MLFLOW_PASSWORD), not a member's")
    client = get_app_client("basic-auth", tracking_uri=uri)
    new_password = secrets.token_urlsafe(PASSWORD_BYTES)
    with _logged_in(service_account, service_password):
        try:
            try:
                client.get_user(name)
            except MlflowException as error:
                if error.error_code != "RESOURCE_DOES_NOT_EXIST":
                    raise
                client.create_user(name, new_password)
                return new_password, True
            client.update_user_password(name, new_password)
            return new_password, False
        except MlflowException as error:
            if error.message.startswith("API request to"):  # MLflow's words for a request that got no answer
                raise AccountError(f"MLflow at {uri} is unreachable (HJEPA_MLFLOW_TRACKING_URI): "
                                   f"{error.message[:300]}") from None
            raise AccountError(f"MLflow at {uri} refused: {error.message}") from None


def service_credentials(settings: Settings) -> tuple[str | None, str | None]:
    """The service's MLflow account: the settings' (HJEPA_MLFLOW_TRACKING_*), else MLflow's own variables,
    which compose.yaml and scripts/topology.sh give the API's environment."""
    user, password = (getattr(settings, field) for field in MLFLOW_CREDENTIAL_ENV)
    if user and password is not None:
        return user, password.get_secret_value()
    return tuple(os.environ.get(name) for name in MLFLOW_CREDENTIAL_ENV.values())


@contextmanager
def _logged_in(user: str, password: str) -> Iterator[None]:
    """MLflow's client reads its account from MLFLOW_TRACKING_USERNAME / _PASSWORD, and its retries
    and timeout, at each request: the service's account and FAIL_FAST_HTTP for the block, then the
    environment as it was."""
    values = dict(zip(MLFLOW_CREDENTIAL_ENV.values(), (user, password))) | FAIL_FAST_HTTP
    before = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in before.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
