import json

import pytest

from shared.wire import (
    MAX_JSON_BYTES,
    AckMsg,
    CommandMsg,
    PoseMsg,
    SyncMsg,
    WireError,
    decode_frame,
    decode_json,
    encode_frame,
    encode_json,
)


def test_frame_round_trip():
    data = encode_frame(7, 123.25, b"\xff\xd8jpeg")
    assert decode_frame(data) == (7, 123.25, b"\xff\xd8jpeg")


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"", "shorter"),
        (b"XXXX" + b"\0" * 20, "magic"),
        (encode_frame(1, float("nan"), b"x"), "not a clock reading"),
        (encode_frame(1, 1e300, b"x"), "not a clock reading"),
        (b"ISF1" + b"\0" * (3 * 1024 * 1024), "limit"),
    ],
)
def test_bad_frames(data, match):
    with pytest.raises(WireError, match=match):
        decode_frame(data)


def test_json_round_trip():
    cmd = CommandMsg(seq=3, t_capture=1.0, t_sent=1.01, linear_x=0.2, angular_z=-0.1)
    assert decode_json(encode_json(cmd)) == cmd
    ack = AckMsg(seq=3, t_recv=1.02, t_apply=1.03, true_x=1.0, true_y=2.0, true_theta=0.5)
    assert decode_json(encode_json(ack)) == ack
    assert isinstance(decode_json(encode_json(PoseMsg(t=1, x=1, y=2, theta=3))), PoseMsg)
    sync = SyncMsg(t1=1.0, t2=6.0, t3=6.001)
    assert decode_json(encode_json(sync)) == sync
    assert decode_json('{"type": "sync", "t1": 1}') == SyncMsg(t1=1.0)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("not json", "not valid JSON"),
        ('{"type": "cmd", "seq": 1}', "t_capture"),
        ('{"type": "ack", "seq": 1, "t_recv": NaN, "t_apply": 1}', "t_recv"),
        ('{"type": "ack", "seq": 1, "t_recv": Infinity, "t_apply": 1}', "t_recv"),
        ('{"type": "ack", "seq": -1, "t_recv": 1, "t_apply": 1}', "seq"),
        ('{"type": "ack", "seq": 1, "t_recv": 1, "t_apply": 1, "extra": 1}', "extra"),
        ('{"type": "launch"}', "type"),
        (
            '{"type": "cmd", "seq": "one", "t_capture": 1, "t_sent": 1, "linear_x": 0, '
            '"angular_z": 0}',
            "seq",
        ),
        ("[1, 2]", "invalid"),
        ('{"type": "sync", "t1": 1, "t2": NaN}', "t2"),
        ('{"type": "sync", "t1": 1e300}', "t1"),
        ("[" * 3000, "nested too deeply"),
        ('{"type": "ack", "seq": 1, "t_recv": 1e300, "t_apply": 1e300}', "t_recv"),
        ('{"type": "ack", "seq": 1, "t_recv": 5, "t_apply": 4}', "before t_recv"),
        ('{"type": "ack", "seq": 1, "t_recv": 1, "t_apply": 1, "true_x": 99999}', "true_x"),
        (json.dumps({"type": "error", "code": "x", "message": "y" * MAX_JSON_BYTES}), "limit"),
    ],
)
def test_bad_json(text, match):
    with pytest.raises(WireError, match=match):
        decode_json(text)
