"""Rotations (quaternions wxyz, SO(3) exp/log, skew): numpy only, no project imports, so that every
package (``rig``, ``fusion``, ``sim``, ...) can use one definition without an import cycle."""
