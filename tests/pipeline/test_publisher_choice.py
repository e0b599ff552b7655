"""Which publish hook a gate worker gets from its settings."""

from __future__ import annotations

from dtccl_cli import main
from services.gate.publish import ZenohReleasePublisher
from services.pipeline.config import PipelineSettings
from services.pipeline.publish import NullPublisher, SignedReleasePublisher, publisher_from_settings


def test_the_settings_choose_the_publisher(tmp_path, monkeypatch, capsys):
    assert main(["keys", "generate", "--out", str(tmp_path / "keys"), "--name", "r"]) == 0
    capsys.readouterr()
    key = tmp_path / "keys" / "r.key"
    monkeypatch.setenv("DTCCL_RELEASE_KEY", str(key))
    monkeypatch.setenv("DTCCL_DATA_DIR", str(tmp_path / "data"))
    assert isinstance(publisher_from_settings(PipelineSettings(release_key=None)), NullPublisher)
    signed = publisher_from_settings(PipelineSettings(release_key=key))
    assert isinstance(signed, SignedReleasePublisher)
    announcing = publisher_from_settings(PipelineSettings(release_key=key, release_announce=True))
    # It opens no session until the first promotion (fork safety): nothing to close here.
    assert isinstance(announcing, ZenohReleasePublisher)
