<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>osiris_ros</name>
  <version>0.1.0</version>
  <description>Osiris: incremental six-layer 3D scene graphs (mesh, paths, plants, planting lines, rows,
    sections) of row-crop farms from a stereo camera, published as JSON for planners.</description>
  <maintainer email="osiris@example.com">Osiris developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-networkx</exec_depend>
  <exec_depend>python3-jsonschema</exec_depend>
  <exec_depend>python3-skimage</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- open3d's wheel links the system libusb -->
  <exec_depend>libusb-1.0</exec_depend>
  <!-- pip-only dependencies (rosdep "-pip" keys; `pip install -r requirements.txt` pins them) -->
  <exec_depend>python3-open3d-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <!-- Not rosdep keys, so not declared here: rerun-sdk (recordings), evo (trajectory metrics) and,
       for tests, spark-dsg. They come from PyPI: `pip install -r requirements.txt`. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-psutil</test_depend>
  <!-- cvxpy: the reference solver the CORAL tests compare against (rosdep key of PyPI's cvxpy) -->
  <test_depend>python3-cvxpy-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
