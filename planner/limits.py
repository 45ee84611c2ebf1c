"""Resource limits on input, in one place. Each is checked at the boundary (a loader or the
command line) before anything is allocated, and the error names the limit.

They are far beyond any real use, and low enough that no input can exhaust the machine's memory
or run for hours: a bad value fails in a second with one line instead.
"""

import math
import os

from planner.errors import InputError

# Files read (JSON, TOML, PNG): the bundled ones are < 1 MB; a 4096 x 4096 map PNG is < 17 MB.
MAX_INPUT_FILE_BYTES = 64 * 1024 * 1024

# Label tables (riskmap --lut): FreeSurferColorLUT.txt names ~1,400 labels and the finest published
# parcellations a few thousand; 100,000 entries parse in ~1 s, the 5 million lines a 64 MB file
# can hold would take a minute.
MAX_LABEL_TABLE_ENTRIES = 100_000

# Risk maps: a 4096 x 4096 px map (16 M px) already takes ~0.5 GB for its distance fields, and
# at 0.05 mm/px a 4096 px side is 20 cm, a whole head; a map needs 2 px for bilinear sampling.
MAX_MAP_SIDE_PX = 4096
MIN_MAP_SIDE_PX = 2

# Pixel size [mm/px]: MRI and CT resolve 0.2 .. 2 mm; finer than 0.05 mm or coarser than 10 mm is a
# unit mistake (a sidecar written in metres or micrometres).
MIN_MM_PER_PX = 0.05
MAX_MM_PER_PX = 10.0

# Probe [mm]: neurosurgical probes are 1 .. 5 mm wide with a few mm of control error; the clearance
# D_c becomes a dilation kernel of D_c / mm_per_px pixels, so it must stay small.
MAX_PROBE_DIAMETER_MM = 20.0
MAX_CONTROL_ERROR_MM = 20.0
# ... and bends no tighter than a 1 mm radius (STING: 100 mm); 1e308 /mm would only overflow the figures.
MAX_PROBE_KAPPA_PER_MM = 1.0
# ... and the dilation's cost grows with the kernel's area: a 128 px radius on a 4096 x 4096 map
# takes ~20 s, a 600 px one (30 mm at 0.05 mm/px) ten minutes.
MAX_CLEARANCE_PX = 128

# Planned path length [mm]: a brain is ~ 200 mm across; a path of 2 m is not a path into it.
MAX_PATH_LENGTH_MM = 2000.0
MAX_PATH_COEFFS = 10  # kappa(s) polynomials of order <= 9 (the planner's max_order)
# A plan.json read back: every candidate is sampled at 1 mm for the recording (2001 samples at the
# length limit), and the selected one at 0.5 mm.
MAX_PLAN_CANDIDATES = 10_000

# A closed-loop run: at most this many controller periods (200 000 x 0.05 s = 2.8 h of insertion,
# about a minute of wall time and 30 MB of log), which bounds speed from below: speed >=
# 1.5 length / (period * steps).
MAX_SIM_STEPS = 200_000
MIN_SIM_STEPS = 10  # and at least this many, for a path to follow and a log to score

# Insertion per controller period [mm]: 1 mm (20 mm/s at 20 Hz); beyond it the law's discrete
# steps and the clearance check between samples no longer describe the path followed.
MAX_STEP_MM = 1.0

# Feedback bandwidth [rad/mm]: errors decay over 1/omega mm of insertion, 1 mm to 1 m.
MIN_OMEGA = 1e-3
MAX_OMEGA = 1.0

# Tracker noise std: an EM tracker errs by ~0.5 mm and 1 deg; 10 mm or 30 deg is no tracker.
MAX_NOISE_MM = 10.0
MAX_NOISE_DEG = 30.0

# Registration error of the entry pose (image to patient: 1-3 mm and a few degrees in practice),
# a run's own (simulate3d --registration) or a study's spread of it per axis: within the tracker's
# noise limits above.
MAX_REGISTRATION_MM = MAX_NOISE_MM
MAX_REGISTRATION_DEG = MAX_NOISE_DEG

# A study's spreads of the tissue and the target: a drawn gain error is clipped to +-0.9 (a gain
# stays positive), so a spread beyond 100 % only piles the draws up at the clip; brain shift is
# reported up to about 2 cm at the cortex and less in depth.
MAX_GAIN_ERROR_STD = 1.0
MAX_TARGET_SHIFT_MM = 20.0

# Additive curvature disturbance [1/mm]: 1 /mm bends the tip on a 1 mm radius, a hundred times
# what a STING probe can steer.
MAX_KAPPA_DISTURBANCE = 1.0

# Actuation delay [s]: a delay is a buffer of delay / period samples; seconds of delay already
# make any feedback law useless.
MAX_DELAY_S = 5.0

# Monte Carlo: runs per controller. Every run is drawn and queued up front (~1 KB and 60 us each)
# and its row kept (~1.5 KB): 100 000 runs of three controllers take ~0.8 GB and, at ~1 s a run,
# 3.5 days on one core.
MAX_RUNS = 100_000
# Workers beyond the CPU count only wait for each other, each holding its ~0.3 GB.
MAX_JOBS = max(2, os.cpu_count() or 1)

# Seeds: numpy accepts any non-negative int, but a 400-digit one is a typing accident.
MAX_SEED = 2**63 - 1

# Headings in one range (A:B:N): a fan has at most 10 000 candidates (planner.workspace), so a
# longer range is refused before its N floats are made.
MAX_HEADINGS = 10_000
# Candidates planned together (plan_many, the entry search): 200 000 take ~15 s and ~0.4 GB;
# ten million would take tens of GB.
MAX_BATCH_CANDIDATES = 200_000

# Headings [rad]: 16 turns either way; beyond it sin and cos of a float lose their precision
# (at 1e17 rad one ulp is 16 rad) and a "heading" is a unit mistake or garbage.
MAX_ANGLE_RAD = 100.0

# spiral postures and a plan file's start and target [mm]: within a kilometre of the origin, so
# that S^4 and x + dx stay well inside a float's range and precision.
MAX_COORDINATE_MM = 1e6

# spiral --batch: entries in one file (each solve takes ~0.1 ms batched).
MAX_BATCH_ENTRIES = 1_000_000


def check_at_most(what: str, value: float, limit: float, unit: str = "") -> None:
    """InputError '<what> <value> <unit> is beyond the limit of <limit> <unit>' when value > limit."""
    if value > limit:
        unit = f" {unit}" if unit else ""
        raise InputError(f"{what} {fmt_number(value)}{unit} is beyond the limit of {fmt_number(limit)}{unit}")


def check_registration(position_mm: float, rotation_rad: float,
                       names=("--registration position", "--registration rotation")) -> None:
    """InputError, naming `names` (position, rotation), unless a registration error of the entry
    pose, or a study's spread of it, is within MAX_REGISTRATION_MM [mm] of position and
    MAX_REGISTRATION_DEG of rotation (given in rad: 1e308 rad has no degrees in a float)."""
    check_at_most(names[0], position_mm, MAX_REGISTRATION_MM, "mm")
    if not rotation_rad <= math.radians(MAX_REGISTRATION_DEG):
        deg = math.degrees(rotation_rad)
        shown = f"{deg:g} deg" if math.isfinite(deg) else f"{rotation_rad:g} rad"
        raise InputError(f"{names[1]} {shown} is beyond the limit of {MAX_REGISTRATION_DEG:g} deg")


def fmt_number(value) -> str:
    """A number for a one-line message: an integer in full up to 20 digits, else its first digits
    and how many it has (a 400-digit --runs would fill the line); a float by %g."""
    if not isinstance(value, int):
        return f"{value:g}"
    digits = str(abs(value))
    return str(value) if len(digits) <= 20 else f"{'-' if value < 0 else ''}{digits[:6]}...({len(digits)} digits)"
