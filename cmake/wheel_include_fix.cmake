# Loaded by colcon as CMAKE_PROJECT_INCLUDE when ROS 2 comes from PyPI wheels (scripts/setup).
#
# Why: the wheels' CMake export files name the include directories of the container they were
# built in (/opt/python/cpXY-cpXY/...). CMake refuses imported targets whose include
# directories do not exist, so an interface package depending on std_msgs fails to configure.
# At the end of the top-level CMakeLists we rewrite those entries to this interpreter's Python
# and NumPy include directories. Nothing outside the build tree is touched.
function(gn_fix_wheel_include_dirs)
  if(NOT Python3_INCLUDE_DIRS)
    find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
  endif()
  get_property(imported_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  foreach(target IN LISTS imported_targets)
    get_target_property(include_dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT include_dirs)
      continue()
    endif()
    set(fixed_dirs "")
    set(changed FALSE)
    foreach(dir IN LISTS include_dirs)
      if(dir MATCHES "^/opt/python/[^/]+/include/python")
        list(APPEND fixed_dirs ${Python3_INCLUDE_DIRS})
        set(changed TRUE)
      elseif(dir MATCHES "^/opt/python/.*numpy/_?core/include")
        list(APPEND fixed_dirs ${Python3_NumPy_INCLUDE_DIRS})
        set(changed TRUE)
      else()
        list(APPEND fixed_dirs "${dir}")
      endif()
    endforeach()
    if(changed)
      list(REMOVE_DUPLICATES fixed_dirs)
      set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${fixed_dirs}")
    endif()
  endforeach()
endfunction()

if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
  cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL gn_fix_wheel_include_dirs)
endif()
