r"""Calibrate while the board turns (docs/live.md).

``sources`` reads bytes from a serial port, standard input, UDP, TCP or a file in a
thread into a bounded queue; ``formats`` turns lines into samples (MotionCal ``Raw:`` and
``Uni:``, CSV, key–value, JSON lines, detected automatically); ``buffer`` keeps the
direction-binned fit buffer and the bounded store of the accepted stream; ``engine``
fits and judges them at a fixed rate; ``session`` drives one run of ``magfit live``;
``terminal`` draws its status line; ``server``, ``writers`` and ``static`` are the browser
view and the send-to-device writers.
"""
