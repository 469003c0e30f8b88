cmake_minimum_required(VERSION 3.16)
project(ceres_metric CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Ceres REQUIRED)
add_executable(ceres_metric ceres_metric.cc)
target_link_libraries(ceres_metric PRIVATE Ceres::ceres)
