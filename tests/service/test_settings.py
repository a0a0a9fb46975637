"""Settings refuse a value out of range with the variable, the value and the accepted range,
whether it comes from the environment or from code; the one config loader reads the settings,
a stored JSON text or the default."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from service.settings import Settings, load_config
from solver import DescriptorConfig


def refusal(**values: object) -> str:
    with pytest.raises(ValidationError) as err:
        Settings(**values)  # type: ignore[arg-type]
    (error,) = err.value.errors()
    return str(error["msg"])


@pytest.mark.parametrize(
    ("variable", "value", "says"),
    [
        ("PHASEDNA_WORKERS", "65", "PHASEDNA_WORKERS=65 is outside 0 .. 64; use 0 to run workers"),
        ("PHASEDNA_PORT", "0", "PHASEDNA_PORT=0 is outside 1 .. 65535"),
        (
            "PHASEDNA_POLL_SECONDS",
            "0.001",
            "PHASEDNA_POLL_SECONDS=0.001 is outside 0.01 .. 60 seconds",
        ),
        ("PHASEDNA_KEEP_ALIVE_SECONDS", "0", "PHASEDNA_KEEP_ALIVE_SECONDS=0 is outside 0.1 .. 600"),
        (
            "PHASEDNA_SEARCH_MAX_BYTES",
            "0",
            "PHASEDNA_SEARCH_MAX_BYTES=0 is outside 1 .. 1073741824 bytes",
        ),
        (
            "PHASEDNA_RENDER_CLIENT_SHARE",
            "0",
            "PHASEDNA_RENDER_CLIENT_SHARE=0 is outside 1 .. 10000",
        ),
        (
            "PHASEDNA_JOB_TIMEOUT_SECONDS",
            "0",
            "PHASEDNA_JOB_TIMEOUT_SECONDS=0 must be greater than 0 seconds; unset it",
        ),
        ("PHASEDNA_JOB_MEMORY_MB", "100", "PHASEDNA_JOB_MEMORY_MB=100 is below 256 MiB"),
        (
            "PHASEDNA_MAX_FACES",
            "many",
            "PHASEDNA_MAX_FACES='many' is not a number; accepted: 1 .. 40000000",
        ),
    ],
)
def test_an_environment_variable_out_of_range_is_named_with_its_range(
    monkeypatch: pytest.MonkeyPatch, variable: str, value: str, says: str
) -> None:
    monkeypatch.setenv(variable, value)
    assert says in refusal()


def test_bounds_are_inclusive_and_the_defaults_are_kept() -> None:
    s = Settings(workers=0, max_vertices=3, port=65535, upload_queue_seconds=0, job_memory_mb=256)
    assert (s.workers, s.max_vertices, s.port, s.job_memory_mb) == (0, 3, 65535, 256)
    d = Settings()
    assert (d.lease_seconds, d.job_timeout_seconds, d.hnsw_ef_search, d.render_queue) == (
        60.0,
        3600.0,
        None,
        16,
    )
    assert Settings(job_timeout_seconds=None).job_timeout_seconds is None


def test_an_unbounded_field_keeps_its_own_message() -> None:
    assert "not a SQLAlchemy URL" in refusal(database_url="not a url")
    assert "PHASEDNA_HOST" in refusal(host="a b")


def test_one_config_loader() -> None:
    custom = DescriptorConfig(k=12)
    default = DescriptorConfig().config_hash
    assert load_config(None).config_hash == default
    assert load_config(Settings()).config_hash == default
    assert (
        load_config(Settings(descriptor_config=custom.to_json())).config_hash == custom.config_hash
    )
    assert load_config(custom.to_json()).config_hash == custom.config_hash
