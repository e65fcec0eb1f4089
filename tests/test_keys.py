import pytest

from shared import keys, messages


def test_keys_are_per_robot():
    assert keys.SCAN.key("tb1") == "snhi/tb1/scan"
    assert keys.GLOBAL_PATH.key("tb2") == "snhi/tb2/path/global"
    assert keys.alive("tb1", "nlp") == "snhi/tb1/alive/nlp"
    assert keys.service("tb1", "nlp/parse") == "snhi/tb1/nlp/parse"


def test_bad_robot_name():
    with pytest.raises(ValueError, match="robot name"):
        keys.SCAN.key("tb 1/evil")


def test_every_topic_names_a_registered_record_and_is_unique():
    assert len({t.suffix for t in keys.TOPICS}) == len(keys.TOPICS)
    for t in keys.TOPICS:
        assert messages.message_types()[t.type.__name__] is t.type
        assert keys.topic_for_key(t.key("tb1")) is t
    assert keys.topic_for_key("other/tb1/scan") is None
