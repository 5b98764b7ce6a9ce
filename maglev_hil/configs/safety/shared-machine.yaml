# Safety limits for a host that stalls now and then: a laptop, a CI runner, a VM shared with
# other work. Such a machine cannot promise a 5 ms watchdog (cyclictest sees wake-ups of
# several ms a few times a minute under ordinary load; docs/realtime.md), so a rig run
# beside it uses a watchdog of 250 ms (`--watchdog-ms 250` on the host, the most
# firmware_protocol allows) and this file gives the host a sensor timeout inside it. Every
# other limit is the default's (configs/safety/default.yaml documents each). For an emulated
# rig, commissioning and tests: a physical disc deserves a machine that holds 5 ms.
sensor:
  max_frame_age_s: 0.1  # a frame queued through a stall of up to 100 ms is still used
  timeout_s: 0.2        # 200 ms without a fresh frame (at any rate): inside the 250 ms
