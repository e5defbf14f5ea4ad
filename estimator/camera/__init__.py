"""The camera filters on the body state of eq (20): the paper's kinetic IEKF and kinematic baseline and open-loop
direct integration (`iekf`), runs of frames in one compiled call (`frame_batch`), the unscented variant (`ukf`)
and the offline smoother (`smoother`)."""
