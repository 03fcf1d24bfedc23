# Perception on a GPU host, the control loop on the robot: two machines, TLS between them.
#
#   robot$      topnav run examples/two-machines.yaml --machine robot
#   perception$ topnav run examples/two-machines.yaml --machine perception
#
# Each launcher prints the operators it starts and the hub it connects to. The robot's
# launcher hosts the hub (tls/ on its address); the perception host's operators connect
# there and answer whichever run asks them (they have no run id of their own).
#
# Certificates (once, on any host; copy ca.pem to both and each host's pair to that host):
#   openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
#       -keyout certs/ca.key -out certs/ca.pem -days 365 -subj "/CN=topnav CA"
#   for m in robot:192.168.1.10 perception:192.168.1.20; do n=${m%%:*}; ip=${m#*:}
#     openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
#         -keyout certs/$n.key -out certs/$n.csr -subj "/CN=$n"
#     echo "subjectAltName=IP:$ip" > certs/$n.ext
#     openssl x509 -req -in certs/$n.csr -CA certs/ca.pem -CAkey certs/ca.key \
#         -set_serial $RANDOM -days 365 -out certs/$n.pem -extfile certs/$n.ext
#   done
# A peer without a certificate signed by that CA is refused (tests/test_remote.py shows it).
# A navigation task then runs on the robot against the perception host's operators:
#   robot$      topnav navigate --dataflow examples/two-machines.yaml --map maps/room ...
# Over a slow link, compress the frames: camera params {wire: {depth: zstd, rgb: jpeg}}
# (`topnav bench transport` measures what each codec costs and saves).
# Paths are relative to this file. Put your hosts' addresses in place of the examples.
version: 1
robot: robot

zenoh:
  endpoint: tls/192.168.1.10:7447   # the hub, on the robot
  hub: robot
  listen:
    robot: [tls/192.168.1.10:0]
    perception: [tls/192.168.1.20:0]
  # mutual: each peer shows its certificate; one without a certificate the CA signed is refused.
  tls: {root_ca: certs/ca.pem, mutual: true}

machines:
  robot: {host: 192.168.1.10, remote: true, certificate: certs/robot.pem,
          private_key: certs/robot.key}
  perception: {host: 192.168.1.20, remote: true, certificate: certs/perception.pem,
               private_key: certs/perception.key}

operators:
  camera:
    machine: robot
    params: {wait_for: [map, embedding, registration, policy, watchdog, planner]}
  embedding:
    machine: perception
    params: {model: efficientnet-lite0, device: cuda}     # or cpu
  registration:
    machine: perception
    # auto: XFeat + LighterGlue in torch on the GPU, the backend a map taught with the
    # defaults was built with; disk+lightglue (the paper's) needs a map built with it.
    params: {backend: auto, mode: robust, device: cuda}
  policy:
    machine: robot
    params: {model: models/navigator.npz}
  watchdog: {machine: robot}
  map: {machine: robot}
  planner: {machine: robot}
  recorder:
    machine: robot
    params: {out: recordings/run.mcap}
  expert: {machine: robot, autostart: false}
  teleop: {machine: robot, autostart: false}
  recorded_camera: {machine: robot, autostart: false}
