import time

from shared.wire import CommandMsg
from ugv_client.process import DELAY_WINDOW, SimulatedUGV, UGVSettings


def command(seq: int, t_sent: float) -> CommandMsg:
    return CommandMsg(seq=seq, t_capture=t_sent, t_sent=t_sent, linear_x=0.1, angular_z=0.0)


def test_one_command_stamped_in_the_future_does_not_stall_the_ugv_for_good():
    ugv = SimulatedUGV(UGVSettings())
    assert ugv.accept(command(1, time.time())).accepted
    # The server's clock stepped 5 s ahead for one command, then back.
    assert ugv.accept(command(2, time.time() + 5.0)).accepted
    verdicts = [ugv.accept(command(3 + k, time.time())).accepted for k in range(DELAY_WINDOW + 5)]
    assert not verdicts[0]  # 5 s later than "usual": stale, while the odd stamp is recent
    assert all(verdicts[DELAY_WINDOW:])  # once it has aged out, commands act again
