cmake_minimum_required(VERSION 3.0.2)
project(yolo_store)

find_package(catkin REQUIRED COMPONENTS
  message_generation
  std_msgs
  geometry_msgs
  sensor_msgs
  visualization_msgs
)

catkin_python_setup()

add_message_files(FILES
  Label.msg
  pom_msg.msg
  pom_Array.msg
  BoundingBox.msg
  BoundingBoxes.msg
  MapObject.msg
  StageTiming.msg
)

add_service_files(FILES
  GetMaxIndex.srv
  Detect.srv
  StorePomArray.srv
  GetObjects.srv
  QueryObjects.srv
  DeleteObject.srv
  ClearMap.srv
)

generate_messages(DEPENDENCIES std_msgs geometry_msgs sensor_msgs)

catkin_package(CATKIN_DEPENDS message_runtime std_msgs geometry_msgs sensor_msgs visualization_msgs)

# Every executable in scripts/ (entry points) and test/nodes/ (rostest nodes)
# gets a wrapper whose shebang is PYTHON_EXECUTABLE (the project's venv).
file(GLOB YOLO_STORE_SCRIPTS RELATIVE ${PROJECT_SOURCE_DIR} CONFIGURE_DEPENDS
  ${PROJECT_SOURCE_DIR}/scripts/*)
file(GLOB YOLO_STORE_TEST_NODES RELATIVE ${PROJECT_SOURCE_DIR} CONFIGURE_DEPENDS
  ${PROJECT_SOURCE_DIR}/test/nodes/*)
catkin_install_python(PROGRAMS ${YOLO_STORE_SCRIPTS} ${YOLO_STORE_TEST_NODES}
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})

install(DIRECTORY launch config rviz
  DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})

if(CATKIN_ENABLE_TESTING)
  find_package(rostest REQUIRED)
  file(GLOB YOLO_STORE_ROSTESTS RELATIVE ${PROJECT_SOURCE_DIR} CONFIGURE_DEPENDS
    ${PROJECT_SOURCE_DIR}/test/*.test)
  foreach(t ${YOLO_STORE_ROSTESTS})
    add_rostest(${t})
  endforeach()
endif()
