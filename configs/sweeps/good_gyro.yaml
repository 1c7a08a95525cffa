# The standard sweep's 72 simulated cells with a 10x better gyro (1e-4 rad/s/sqrt(Hz), the estimators
# told so), no real log: the heading drift from the standing start's gyro-bias estimate, which sets most
# of every estimator's error on the standard sweep, shrinks tenfold, and what is left compares the
# fusion of the legs and the IMU (docs/sweep.md, "What decides graph against ekf").
#   fgquad sweep configs/sweeps/good_gyro.yaml --out out/good_gyro --estimators ekf,graph,batch
extends: standard.yaml                          # its robots, gaits, speeds, seeds, rules and lap
estimators: [ekf, graph, batch]
overrides:                                      # merged over standard.yaml's
  sim: {imu: {gyro_noise: 1.0e-4}}
  imu_noise: {gyro_noise: 1.0e-4}
logs: []                                        # not the real lap (its gyro is the Go1's own)
