"""The synthetic RGB-D hazmat generator behind ``hazviz synth``: scenes of placards on boards, walls
and floors, rendered with a sensor's depth noise and written in the dataset folder layout (and as
YOLO crops for training), plus the photometric degradations that training shares."""
