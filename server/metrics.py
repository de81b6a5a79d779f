"""The server's Prometheus metrics (``/metrics``): one registry per runtime."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.frames = Counter(
            "ispace_frames_total", "Camera frames received", registry=self.registry
        )
        self.bad_frames = Counter(
            "ispace_bad_frames_total", "Frames refused", registry=self.registry
        )
        self.superseded_frames = Counter(
            "ispace_superseded_frames_total",
            "Frames replaced by a newer one before the server could process them",
            registry=self.registry,
        )
        self.unsynced_frames = Counter(
            "ispace_unsynced_frames_total",
            "Frames skipped while a new camera connection's clock was not yet synchronized",
            registry=self.registry,
        )
        self.commands = Counter("ispace_commands_total", "Commands sent", registry=self.registry)
        self.processing = Histogram(
            "ispace_frame_processing_seconds",
            "Frame received to command sent",
            buckets=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1),
            registry=self.registry,
        )
        self.rtt = Gauge("ispace_rtt_seconds", "Round-trip time to the UGV", registry=self.registry)
        self.gain = Gauge("ispace_gain", "Current GSM gain", registry=self.registry)
        self.loop_delay = Gauge(
            "ispace_loop_delay_seconds", "Frame capture to command applied", registry=self.registry
        )
        self.camera_latency = Gauge(
            "ispace_camera_latency_seconds", "Frame capture to received", registry=self.registry
        )
        self.camera_clock_offset = Gauge(
            "ispace_camera_clock_offset_seconds",
            "Camera clock minus the server's (NTP-style estimate)",
            registry=self.registry,
        )
        self.rejected = Counter(
            "ispace_commands_rejected_total",
            "Commands the UGV refused as stale or out of order",
            registry=self.registry,
        )
        self.poses_refused = Counter(
            "ispace_poses_refused_total",
            "Detections refused as where the UGV could not have driven (server.pose_gate)",
            registry=self.registry,
        )
        self.replans = Counter(
            "ispace_replans_total",
            "Fields re-solved because what the camera sees changed",
            registry=self.registry,
        )
        self.replan = Histogram(
            "ispace_replan_seconds",
            "Time to re-solve the field on a changed live map",
            buckets=(0.002, 0.005, 0.01, 0.015, 0.02, 0.05, 0.1, 0.2, 0.5),
            registry=self.registry,
        )
        self.peers_closed = Counter(
            "ispace_peers_closed_total",
            "WebSocket peers closed by the server, by kind of peer and reason",
            ["peer", "reason"],
            registry=self.registry,
        )
        self.interrupted_runs = Counter(
            "ispace_interrupted_runs_total",
            "Runs found open at start-up (the server had died mid-run) and closed",
            registry=self.registry,
        )
