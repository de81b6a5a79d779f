"""One hierarchy of typed failures, and one table from each class to its HTTP status and
WebSocket close code: every subclass of IspaceError in the packages is in the table, and
the app answers each with the status and the code (``error``) the table and the class
give."""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Iterator
from types import ModuleType

import pytest
from fastapi.testclient import TestClient

from server.api.errors import STATUS, close_code_of, status_of
from shared.errors import IspaceError

PACKAGES = ("shared", "server", "ugv_client", "camera_sim", "experiments", "netem")
# Close codes an endpoint must never send (RFC 6455 7.4.1: 1005, 1006 and 1015 only
# report what happened), and the range it may send (1000-2999 registered, 3000-4999
# for libraries and applications).
RESERVED_CLOSE_CODES = {1004, 1005, 1006, 1015}


def modules() -> Iterator[ModuleType]:
    for name in PACKAGES:
        package = importlib.import_module(name)
        yield package
        for info in pkgutil.walk_packages(package.__path__, prefix=f"{name}."):
            yield importlib.import_module(info.name)


def subclasses(cls: type) -> Iterator[type]:
    for sub in cls.__subclasses__():
        yield sub
        yield from subclasses(sub)


def ours() -> list[type[IspaceError]]:
    """Every subclass defined in the packages (not in tests), all modules imported."""
    for _ in modules():
        pass
    found = {c for c in subclasses(IspaceError) if c.__module__.split(".")[0] in PACKAGES}
    return sorted(found, key=lambda c: f"{c.__module__}.{c.__qualname__}")


ERRORS = ours()


def test_the_walk_finds_the_errors_of_every_module_that_defines_one() -> None:
    names = {c.__name__ for c in ERRORS}
    assert {"BadImage", "WireError", "InvalidUGVId", "UGVBusy", "StoreUnavailable"} <= names
    assert {"UGVNotFound", "LinkTooSlow", "InvalidTransition", "WorkspaceBusy"} <= names
    assert len(ERRORS) >= 24


@pytest.mark.parametrize("cls", ERRORS, ids=lambda c: c.__name__)
def test_every_error_class_is_in_the_table(cls: type[IspaceError]) -> None:
    assert cls in STATUS, f"{cls.__module__}.{cls.__name__} has no HTTP status or close code"
    http, ws_close = STATUS[cls]
    assert 400 <= http <= 599
    assert 1000 <= ws_close <= 4999 and ws_close not in RESERVED_CLOSE_CODES
    err = cls("why")
    assert (status_of(err), close_code_of(err)) == (http, ws_close)


@pytest.mark.parametrize("cls", ERRORS, ids=lambda c: c.__name__)
def test_every_error_class_declares_its_own_code(cls: type[IspaceError]) -> None:
    """Or it is one case of a family of ours that shares one code on the wire (NoRun and
    NoPlan are the API's ``not_found``): the class tells the cases apart in Python."""
    family = next(c for c in cls.__mro__ if "code" in vars(c))
    assert family in ERRORS and cls.code != IspaceError.code
    assert STATUS[cls] == STATUS[family]
    assert cls.fault in ("local", "remote")
    if cls.fault == "local":  # our failure is never answered as the caller's
        assert STATUS[cls].http >= 500


def test_codes_are_unique_and_the_table_holds_nothing_else() -> None:
    codes = [c.code for c in ERRORS if "code" in vars(c)]
    assert len(codes) == len(set(codes)), sorted(codes)
    assert set(STATUS) == set(ERRORS)


def test_the_ugv_client_reads_the_busy_close_as_a_refusal() -> None:
    """The UGV retries slowly after a 1008 (policy violation), the code it is sent when
    its id is taken; a bad id is a refusal too."""
    from server.errors import UGVBusy
    from shared.errors import InvalidUGVId

    assert close_code_of(UGVBusy("taken")) == 1008
    assert close_code_of(InvalidUGVId("bad")) == 1008


@pytest.fixture(scope="module")
def raising_client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    """The real app, with one more route that raises the error class it is named."""
    from server.app import create_app
    from server.settings import ServerSettings

    db = tmp_path_factory.mktemp("errors") / "runs.sqlite3"
    app = create_app(ServerSettings(ISPACE_TOKEN="errors-test-token", db_path=db))
    by_name = {c.__name__: c for c in ERRORS}

    def boom(name: str) -> None:
        raise by_name[name](f"a {name} for the test")

    app.add_api_route("/boom/{name}", boom)
    with TestClient(app) as client:
        yield client


@pytest.mark.parametrize("cls", ERRORS, ids=lambda c: c.__name__)
def test_the_app_answers_each_error_with_its_status_and_code(
    raising_client: TestClient, cls: type[IspaceError]
) -> None:
    r = raising_client.get(f"/boom/{cls.__name__}")
    assert r.status_code == STATUS[cls].http
    assert r.json() == {"error": cls.code, "detail": f"a {cls.__name__} for the test"}
