import time

from shared.wire import CommandMsg
from ugv_client.process import MAX_COMMAND_AGE_S, SimulatedUGV, UGVSettings


def command(seq: int, t_sent: float, echo: tuple[int, float] | None = None) -> CommandMsg:
    return CommandMsg(
        seq=seq,
        t_capture=t_sent,
        t_sent=t_sent,
        linear_x=0.1,
        angular_z=0.0,
        ack_seq=None if echo is None else echo[0],
        t_ack_recv=None if echo is None else echo[1],
    )


def drive(
    ugv: SimulatedUGV, n: int, down_s: float = 0.0, ahead_s: float = 0.0, first: int = 1
) -> list[str]:
    """``n`` commands from a server whose clock is ``ahead_s`` ahead of the UGV's, each
    ``down_s`` on its way, echoing each acknowledgement (which takes no time back)."""
    echo, verdicts = None, []
    for seq in range(first, first + n):
        ack = ugv.accept(command(seq, time.time() + ahead_s - down_s, echo))
        echo = (ack.seq, ack.t_apply + ahead_s)
        verdicts.append(ack.verdict)
    return verdicts


def test_the_default_age_limit_is_absolute_and_stated():
    assert UGVSettings().max_age_s == MAX_COMMAND_AGE_S == 6.5


def test_commands_are_acted_on_once_the_servers_clock_is_known():
    ugv = SimulatedUGV(UGVSettings())
    verdicts = drive(ugv, 10, ahead_s=40.0)  # the server's clock 40 s ahead: no matter
    assert verdicts[0] == "unsynced" and set(verdicts[1:]) == {"accepted"}
    assert ugv.intake.twist(time.time()) == (0.1, 0.0)


def test_commands_older_than_the_limit_are_refused_for_as_long_as_that_lasts():
    ugv = SimulatedUGV(UGVSettings(max_age_s=1.0))
    assert drive(ugv, 5)[-1] == "accepted"
    verdicts = drive(ugv, 100, down_s=1.5, first=6)
    assert set(verdicts[20:]) == {"stale"}
    assert ugv.intake.last_age_s is not None and ugv.intake.last_age_s >= 1.5 - 0.01
