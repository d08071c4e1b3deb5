"""``python -m app.robot.fakebot [flags]``."""

from app.robot.fakebot.cli import main

raise SystemExit(main())
