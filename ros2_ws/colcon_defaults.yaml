# colcon reads this file when it runs in this directory (colcon-defaults' workspace file):
#   cd ros2_ws && colcon build --symlink-install && source install/setup.bash
# builds the packages of ../src into ros2_ws/{build,install,log}; `colcon test` runs their tests.
build:
  base-paths: ["../src"]
test:
  base-paths: ["../src"]
list:
  base-paths: ["../src"]
graph:
  base-paths: ["../src"]
info:
  base-paths: ["../src"]
test-result:
  test-result-base: build
