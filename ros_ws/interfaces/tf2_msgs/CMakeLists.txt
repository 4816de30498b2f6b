# tf2_msgs/msg/TFMessage from its .msg file, with the ROS 2 Jazzy PyPI wheels (no ROS install).
# Built and installed into the venv prefix by ./setup.sh (scripts/build_interfaces.sh).
cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

# The message wheels' exported <pkg>__rosidl_generator_py targets name the Python and numpy
# include directories of the machine the wheels were built on (/opt/python/cp311-cp311/...).
# Point them at this interpreter's, or compiling the Python type support fails.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  if(_target MATCHES "__rosidl_generator_py$")
    set_target_properties(${_target} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
