"""Perception: what moves. The planar scan cut into segments and person-sized candidates
(:mod:`autonomy.perception.segments`), Kalman tracks of people with their prediction
(:mod:`autonomy.perception.tracker`, :mod:`autonomy.perception.motion`), and which scan
elements a moving track owns (so the occupancy map can leave a walking person out)."""

from autonomy.perception.background import BackgroundMemory
from autonomy.perception.motion import (
    cv_process_noise,
    cv_transition,
    predict_track,
    speed_sigma,
)
from autonomy.perception.segments import (
    PersonCandidate,
    Segment,
    check_pose,
    check_scan,
    person_candidates,
    person_centre,
    scan_points,
    segment_scan,
)
from autonomy.perception.tracker import (
    MovingObstacleTracker,
    Track,
    TrackerConfig,
    shield_tracks,
)

__all__ = [
    "BackgroundMemory", "MovingObstacleTracker", "PersonCandidate", "Segment", "Track",
    "TrackerConfig", "check_pose", "check_scan", "cv_process_noise", "cv_transition",
    "person_candidates", "person_centre", "predict_track", "scan_points", "segment_scan",
    "shield_tracks", "speed_sigma",
]
