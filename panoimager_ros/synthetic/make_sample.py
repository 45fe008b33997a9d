"""Write the bundled demo sample deterministically.

``python -m panoimager_ros.synthetic.make_sample -o DIR`` writes

* ``DIR/demo_bag/`` — a rosbag2 bag (mcap storage: ``metadata.yaml`` + ``demo_bag.mcap``) of
  4 JPEG panoramas (1024 x 512) of the procedural room along an ORBIT trajectory, with the
  ``/slam/status`` and ``/ground_truth/pose`` topics (see :mod:`panoimager_ros.synthetic.writer`);
* ``DIR/demo_gt.tum`` — the same ground-truth poses (world_from_cam) as a TUM file.
"""

from __future__ import annotations

import argparse
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from panoimager_ros.io.tum import write_tum
from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture
from panoimager_ros.synthetic.writer import BagStorage, ImageFormat, write_bag

DEFAULT_DIR = Path(__file__).resolve().parent / "sample"


@dataclass(frozen=True)
class SampleConfig:
    """What the bundled demo sample holds."""

    kind: TrajectoryKind = TrajectoryKind.ORBIT  # trajectory of the demo capture
    num_panos: int = 4  # panoramas in the bag
    height: int = 512  # ERP rows (width is twice this)
    seed: int = 0  # scene texture and trajectory seed
    jpeg_quality: int = 90  # JPEG quality of the compressed panoramas
    bag_name: str = "demo_bag"  # bag directory name inside the output folder


def make_sample(out_dir: Path = DEFAULT_DIR, config: SampleConfig = SampleConfig()) -> Path:
    """Render and write the sample; replaces an existing bag of the same name. Returns the bag path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    capture = make_capture(config.kind, num_panos=config.num_panos, height=config.height, seed=config.seed)
    bag = out_dir / config.bag_name
    if bag.exists():
        shutil.rmtree(bag)
    write_bag(capture, bag, storage=BagStorage.MCAP, image_format=ImageFormat.JPEG,
              jpeg_quality=config.jpeg_quality)
    write_tum(out_dir / "demo_gt.tum", [p.stamp for p in capture.panoramas],
              [p.world_from_cam_gt for p in capture.panoramas])  # type: ignore[misc]
    return bag


def main(argv: Sequence[str] | None = None) -> int:
    """Write the sample to ``--out`` and print its size."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("-o", "--out", type=Path, default=DEFAULT_DIR, help="output folder")
    parser.add_argument("--height", type=int, default=SampleConfig.height, help="ERP rows (width = 2 x rows)")
    args = parser.parse_args(argv)
    bag = make_sample(args.out, SampleConfig(height=args.height))
    size = sum(f.stat().st_size for f in bag.iterdir())
    print(f"wrote {bag} ({size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
