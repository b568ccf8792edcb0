"""What bench JSONs say of the machine: its CPU, its flags and its speed at the time."""
import math

import cv2

from sginit_ros.cpu_info import FLAGS_OF_INTEREST, machine_summary, reference_dis_ms


def test_the_speed_reference_is_a_time_and_leaves_opencvs_threads_alone():
    threads = cv2.getNumThreads()
    ms = reference_dis_ms(calls=3)
    assert math.isfinite(ms) and 0 < ms < 10_000
    assert cv2.getNumThreads() == threads


def test_the_machine_summary_names_cpu_flags_and_speed():
    summary = machine_summary()
    assert summary["cores"] >= 1 and set(summary["flags"]) == set(FLAGS_OF_INTEREST)
    assert summary["reference_dis_ms"] > 0
