"""Collecting self-labelled data: way points for the wrist camera, and (later) the tracking loop that saves frames."""
