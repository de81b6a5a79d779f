import pytest

from shared.wire import Verdict
from ugv_client.intake import (
    MAX_COMMAND_AGE_S,
    CommandIntake,
    IntakeParams,
    VelocityCommand,
)


def cmd(seq, t, v=0.2, w=0.1):
    return VelocityCommand(seq, t, v, w)


class Link:
    """A server and a UGV whose clocks differ by ``offset_s`` (UGV minus server), with
    ``down_s`` of delay on commands and ``up_s`` on acknowledgements. Commands echo the
    newest acknowledgement, as the server does; the UGV acknowledges at once."""

    def __init__(self, intake, offset_s=0.0, down_s=0.0, up_s=0.0, period_s=1 / 15):
        self.intake, self.offset_s, self.down_s, self.up_s = intake, offset_s, down_s, up_s
        self.period_s = period_s
        self.t = 1000.0  # the server's clock
        self.seq = 0
        self.acks: list[tuple[int, float]] = []  # (seq, arrival on the server's clock)

    def step(self, v=0.2):
        """Send one command now and advance a frame; the verdict and the age bound."""
        self.seq += 1
        echo = max((a for a in self.acks if a[1] <= self.t), default=None)
        command = VelocityCommand(
            self.seq,
            self.t,
            v,
            0.0,
            None if echo is None else echo[0],
            None if echo is None else echo[1],
        )
        arrival = self.t + self.down_s + self.offset_s  # on the UGV's clock
        verdict = self.intake.offer(command, arrival)
        self.intake.acknowledged(self.seq, arrival)
        self.acks.append((self.seq, arrival - self.offset_s + self.up_s))
        self.t += self.period_s
        return verdict, self.intake.last_age_s


def test_newest_command_wins_and_old_ones_are_rejected():
    intake = CommandIntake(IntakeParams(max_age_s=None))
    assert intake.offer(cmd(5, 1.0), 1.1) == Verdict.ACCEPTED
    assert intake.offer(cmd(4, 0.9, v=9), 1.2) == Verdict.OUT_OF_ORDER
    assert intake.offer(cmd(5, 1.0, v=9), 1.2) == Verdict.OUT_OF_ORDER
    assert intake.twist(1.2) == (0.2, 0.1)


def test_without_an_agreed_clock_no_command_is_taken_as_fresh():
    link = Link(CommandIntake(IntakeParams(max_age_s=1.0)), offset_s=50.0, down_s=0.05)
    assert link.step() == (Verdict.UNSYNCED, None)  # its age cannot be told yet
    assert link.intake.twist(link.t + 50) == (0.0, 0.0)
    # The next command echoes the first acknowledgement, which completes an exchange:
    # from then on the age is known.
    assert {link.step()[0] for _ in range(5)} == {Verdict.ACCEPTED}


@pytest.mark.parametrize("offset_s", [0.0, -3600.0, 12.5])
def test_the_age_is_measured_on_the_servers_clock_whatever_the_ugvs(offset_s):
    link = Link(CommandIntake(IntakeParams(max_age_s=0.5)), offset_s, down_s=0.03, up_s=0.03)
    results = [link.step() for _ in range(40)]
    assert {v for v, _ in results[3:]} == {Verdict.ACCEPTED}
    # Symmetric: the bound is the round trip, never less than the true 30 ms.
    assert all(0.03 - 1e-9 <= age <= 0.06 + 1e-9 for _, age in results[3:])


@pytest.mark.parametrize("down_s", [1.5, 3.0])
def test_a_sustained_delay_on_the_command_link_never_slides_back_to_accepted(down_s):
    """The hostile review: with the minimum of recent delays as the clock, +1.5 s on the
    command link was refused for 63 commands and then executed, 1.55 s old."""
    link = Link(CommandIntake(IntakeParams(max_age_s=1.0)), offset_s=7.0)
    assert link.step()[0] == Verdict.UNSYNCED
    for _ in range(30):
        assert link.step()[0] == Verdict.ACCEPTED
    link.down_s = down_s  # raised mid-run, all of it on the command link
    results = [link.step() for _ in range(300)]  # 20 s at 15 Hz
    settled = results[int(down_s * 15) + 20 :]
    assert {v for v, _ in settled} == {Verdict.STALE}
    assert all(age >= down_s - 1e-6 for _, age in settled)  # the bound holds
    assert link.intake.twist(link.t + 7.0) == (0.0, 0.0)
    link.down_s = 0.0  # the link recovers: once fast exchanges outnumber slow ones in
    # the clock's window, fresh commands act again
    assert {link.step()[0] for _ in range(10)} == {Verdict.ACCEPTED}


def test_the_default_limit_admits_the_largest_designed_delay():
    link = Link(CommandIntake(IntakeParams(max_age_s=MAX_COMMAND_AGE_S)), down_s=2.5)
    assert {link.step()[0] for _ in range(100)} - {Verdict.UNSYNCED} == {Verdict.ACCEPTED}
    # All 2.5 s of the loop on the command link, each way (as a netem proxy delays it).
    both = Link(CommandIntake(IntakeParams(max_age_s=MAX_COMMAND_AGE_S)), down_s=2.5, up_s=2.5)
    assert {both.step()[0] for _ in range(100)} - {Verdict.UNSYNCED} == {Verdict.ACCEPTED}


def test_stale_commands_are_refused_once_synced():
    link = Link(CommandIntake(IntakeParams(max_age_s=0.5)), down_s=0.01, up_s=0.01)
    for _ in range(5):
        link.step()
    late = VelocityCommand(link.seq + 1, link.t - 2.0, 0.3, 0.0)  # sent 2 s ago
    assert link.intake.offer(late, link.t + 0.01) == Verdict.STALE


def test_watchdog_stops_when_commands_stop():
    intake = CommandIntake(IntakeParams(cmd_timeout_s=0.5, max_age_s=None))
    assert intake.twist(0.0) == (0.0, 0.0)
    intake.offer(cmd(1, 0.0), 1.0)
    assert intake.twist(1.4) == (0.2, 0.1)
    assert intake.twist(1.6) == (0.0, 0.0)
    assert intake.expires_at() == 1.5


def test_halt_stops_at_once_and_only_a_newer_command_moves_again():
    intake = CommandIntake(IntakeParams(cmd_timeout_s=0.5, max_age_s=None))
    intake.offer(cmd(1, 0.0), 1.0)
    intake.halt()  # the link closed
    assert intake.twist(1.01) == (0.0, 0.0)
    assert intake.offer(cmd(1, 0.0), 1.02) == Verdict.OUT_OF_ORDER
    assert intake.offer(cmd(2, 1.0), 1.03) == Verdict.ACCEPTED
    assert intake.twist(1.04) == (0.2, 0.1)
