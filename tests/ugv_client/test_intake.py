from ugv_client.intake import CommandIntake, IntakeParams, VelocityCommand, Verdict


def cmd(seq, t, v=0.2, w=0.1):
    return VelocityCommand(seq, t, v, w)


def test_newest_command_wins_and_old_ones_are_rejected():
    intake = CommandIntake()
    assert intake.offer(cmd(5, 1.0), 1.1) == Verdict.ACCEPTED
    assert intake.offer(cmd(4, 0.9, v=9), 1.2) == Verdict.OUT_OF_ORDER
    assert intake.offer(cmd(5, 1.0, v=9), 1.2) == Verdict.OUT_OF_ORDER
    assert intake.twist(1.2) == (0.2, 0.1)


def test_stale_commands_are_rejected():
    intake = CommandIntake(IntakeParams(max_age_s=0.5))
    assert intake.offer(cmd(1, 0.0), 0.7) == Verdict.STALE
    assert intake.twist(0.7) == (0.0, 0.0)
    assert intake.offer(cmd(2, 0.5), 0.7) == Verdict.ACCEPTED


def test_watchdog_stops_when_commands_stop():
    intake = CommandIntake(IntakeParams(cmd_timeout_s=0.5))
    assert intake.twist(0.0) == (0.0, 0.0)
    intake.offer(cmd(1, 0.0), 1.0)
    assert intake.twist(1.4) == (0.2, 0.1)
    assert intake.twist(1.6) == (0.0, 0.0)
    assert intake.expires_at() == 1.5
