"""How long each lesson takes: the server's share (every experiment a passing student runs,
timed), and a class's share estimated from what a student must read, work out and do.

    .venv/bin/python benchmarks/bench_lessons.py

The student's time is a model, stated so it can be checked: reading the lesson's text
at 120 words a minute (technical text with equations), 1.5 minutes per number to work
out and enter, 0.5 minutes per choice, 0.5 minutes per run to watch and read, one failed
try per step with checks (1 minute: what is off, the hint, a second run), and three more
runs (1.5 minutes) in a step where the student tunes a parameter towards a bound.
"""

from __future__ import annotations

import re
import time

from app.core.params import LabParams, apply_patch
from app.runtime.lessons import LessonBook, load_lessons

WPM = 120.0
PER_NUMBER_MIN = 1.5
PER_CHOICE_MIN = 0.5
PER_RUN_MIN = 0.5
RETRY_MIN = 1.0
TUNING_MIN = 1.5


class Bike:
    def __init__(self) -> None:
        self.id = "bench"
        self.params = LabParams()

    def update_params(self, patch) -> None:
        self.params = apply_patch(self.params, patch)

    def reset(self, lean_deg: float = 0.0) -> None:
        pass


def words(text: str) -> int:
    text = re.sub(r"\$\$.*?\$\$", " eq ", text, flags=re.S)
    return len(re.findall(r"[A-Za-zθλτωαβ]+", text))


def main() -> None:
    lessons = load_lessons()
    book = LessonBook(lessons)
    total = 0.0
    print(f"{'lesson':<20} {'words':>6} {'inputs':>6} {'runs':>5} {'server s':>9} {'minutes':>8}")
    for name, lesson in lessons.items():
        bike = Bike()
        book.start(bike, name)
        n_words = words(lesson.physics) + sum(words(s.text) for s in lesson.steps)
        n_inputs = sum(len(s.inputs) for s in lesson.steps)
        runs = [s for s in lesson.steps if s.experiment is not None]
        server = []
        for i, step in enumerate(lesson.steps):
            if step.experiment is None or step.experiment.name == "robot_readback":
                continue
            for spec in step.inputs:  # any value will do: only the run is timed here
                if spec.when == "before":
                    v = spec.choices[0] if spec.choices else (spec.hi or 1.0) / 2 if spec.hi else 1.0
                    if spec.name == "samples":
                        v = 200
                    book.enter(bike, name, i, {spec.name: v})
            t0 = time.perf_counter()
            book.run(bike, name, i)
            server.append(time.perf_counter() - t0)
        checked = sum(1 for s in lesson.steps if s.checks)
        numbers = sum(1 for s in lesson.steps for x in s.inputs if not x.choices)
        choices = n_inputs - numbers
        tuning = sum(1 for s in lesson.steps if s.experiment is not None and lesson.setup.controls
                     and any(n.startswith("run.") for c in s.checks for e in c.expressions()
                             for n in e.names))
        minutes = (n_words / WPM + PER_NUMBER_MIN * numbers + PER_CHOICE_MIN * choices
                   + PER_RUN_MIN * len(runs) + RETRY_MIN * checked + TUNING_MIN * tuning)
        total += minutes
        print(f"{name:<20} {n_words:>6} {n_inputs:>6} {len(runs):>5} {sum(server):>9.2f} "
              f"{minutes:>8.1f}   (file says {lesson.minutes})")
    print(f"all lessons: {total:.0f} minutes")


if __name__ == "__main__":
    main()
