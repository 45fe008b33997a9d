"""Sphere / camera geometry core: ERP convention, charts, SE(3)/Sim(3), RGB-D warping."""
